"""The incremental pose graph: gtsam.ISAM2 over Pose3 nodes of one or more sessions.

Factors (all built in backend.factors):
  1. odometry  BetweenFactorPose3 with the frontend's information; all-zero information (an ok=False
     step) becomes a *weak* between factor (weak_rot_sigma_rad / weak_trans_sigma_m): the chain stays
     connected, the step carries no confidence.
  2. verified place constraint (T_i_j given): robust BetweenFactorPose3 (the constraint's kernel).
  3. appearance-only place constraint (T_i_j None): robust position-only factor t_j - t_i = 0 with
     position_sigma_m; it pulls positions together and leaves rotations free.
  4. GPS: robust (Huber) GPSFactor on the node's position.
  5. priors (``fixed`` = a very strong prior), the anchor links of localization sessions.
Sessions other than 0 are joined to the map frame by backend.anchors (read its docstring).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from backend import factors as F
from backend.anchors import SessionsMixin, SessionState
from backend.errors import BackendError
from backend.gating import passes_gate
from backend.keys import node_key
from backend.records import FactorRecord, SessionTrajectory
from backend.types import BatchStats, GpsMeasurement, NodeKey, OdometryEdge, PlaceConstraint, PoseGraphParams, UpdateStats

log = logging.getLogger(__name__)


class PoseGraph(SessionsMixin):
    """iSAM2 pose graph over NodeKey(session, index) nodes; poses are (4, 4) T_map_node."""

    def __init__(self, params: PoseGraphParams | None = None):
        import gtsam

        self.params = params or PoseGraphParams()
        self._isam = self._new_isam()
        self.records: list[FactorRecord] = []
        self._queue: list[FactorRecord] = []  # ready for the next update
        self._new_values: dict[int, np.ndarray] = {}  # map-frame initial values not yet in iSAM2
        self._in_isam: set[int] = set()
        self._sessions: dict[int, SessionState] = {0: SessionState(0, anchored=True)}
        self._nodes: dict[int, set[int]] = {0: set()}
        self._place: list[PlaceConstraint] = []
        self._prior_on_map = False
        self._has_gps_on_map = False
        self._estimate: gtsam.Values | None = None
        self._gated_since_update = 0
        self._flushed_seconds = 0.0  # updates run early for gating, reported by the next update()
        self._weak_info = F.sigmas_information(self.params.weak_rot_sigma_rad, self.params.weak_trans_sigma_m)
        self._fixed_info = F.sigmas_information(self.params.fixed_sigma, self.params.fixed_sigma)

    def _new_isam(self):
        import gtsam

        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.params.relinearize_threshold)
        p.relinearizeSkip = self.params.relinearize_skip
        if self.params.factorization.upper() not in ("CHOLESKY", "QR"):
            raise ValueError(f"factorization must be CHOLESKY or QR, got {self.params.factorization!r}")
        p.setFactorization(self.params.factorization.upper())
        return gtsam.ISAM2(p)

    # ---------------------------------------------------------------- nodes
    def has_node(self, key: NodeKey) -> bool:
        return key.session in self._nodes and key.index in self._nodes[key.session]

    def add_node(self, key: NodeKey, T_initial: np.ndarray) -> None:
        """Add a node at an initial pose in its session's frame (session 0 / anchored: the map frame
        via the current anchor estimate). With ``fixed_map`` a session-0 node is held at this pose."""
        T = F.check_pose(T_initial, f"initial pose of {key}")
        st = self._session(key.session)
        if self.has_node(key):
            raise ValueError(f"node {key} already exists")
        self._nodes[key.session].add(key.index)
        if not st.anchored:
            st.local[key.index] = T.copy()
            if st.first_index is None:
                st.first_index = key.index
                if st.join_on_first_node:
                    self._join(st, st.guess)
            return
        T_map = T if key.session == 0 else self.session_anchor(key.session) @ T
        self._new_values[node_key(key)] = T_map
        if key.session == 0 and self.params.fixed_map:
            self._add_prior_factor(key, T_map, self._fixed_info, robust_kernel=None)

    def add_prior(self, key: NodeKey, T_w: np.ndarray, information: np.ndarray, fixed: bool = False) -> None:
        """A map-frame pose prior; ``fixed`` replaces the information by a very strong one.
        A missing node is created at T_w; on a pending session it anchors the session."""
        T_w = F.check_pose(T_w, f"prior on {key}")
        info = self._fixed_info if fixed else F.check_information(information, f"prior on {key}")
        st = self._session(key.session)
        if not self.has_node(key):
            if st.anchored:
                self.add_node(key, T_w if key.session == 0 else np.linalg.inv(self.session_anchor(key.session)) @ T_w)
            else:
                self.add_node(key, np.linalg.inv(st.guess) @ T_w)
        if not st.anchored:
            self._join(st, T_w @ np.linalg.inv(st.local[key.index]))
        self._add_prior_factor(key, T_w, info, robust_kernel=None)

    def _add_prior_factor(self, key: NodeKey, T_w: np.ndarray, info: np.ndarray, robust_kernel) -> None:
        import gtsam

        f = gtsam.PriorFactorPose3(node_key(key), F.to_pose3(T_w), F.gaussian(info, self._weak_info, f"prior on {key}"))
        if key.session == 0:
            self._prior_on_map = True
        self._add_record(FactorRecord("prior", f, f, frozenset()))

    # ---------------------------------------------------------------- factors
    def add_odometry(self, i: NodeKey, j: NodeKey, T_i_j: np.ndarray, information: np.ndarray) -> None:
        """Odometry T_i_j (pose of j in i) with information (6, 6) in (rx, ry, rz, tx, ty, tz) order.

        A missing j (or i) is created from the other by composition. All-zero information (an
        ok=False step) gives a weak factor: connected, but no confidence."""
        import gtsam

        if i.session != j.session:
            raise ValueError(f"odometry must stay within one session, got {i} -> {j}")
        T = F.check_pose(T_i_j, f"odometry {i}->{j}")
        info = np.asarray(information, dtype=np.float64)
        weak = info.shape == (6, 6) and not np.any(info)
        noise = F.gaussian(self._weak_info if weak else info, self._weak_info, f"odometry information {i}->{j}")
        if not self.has_node(i) and not self.has_node(j):
            raise KeyError(f"odometry {i}->{j}: neither node exists; add_node or add_prior the first one")
        st = self._session(i.session)
        if not self.has_node(j):
            self.add_node(j, self._session_pose(i) @ T)
        elif not self.has_node(i):
            self.add_node(i, self._session_pose(j) @ np.linalg.inv(T))
        f = gtsam.BetweenFactorPose3(node_key(i), node_key(j), F.to_pose3(T), noise)
        waits = frozenset() if st.anchored else frozenset({i.session})
        self._add_record(FactorRecord("odometry", f, f, waits))

    def add_odometry_edge(self, e: OdometryEdge) -> None:
        self.add_odometry(e.i, e.j, e.T_i_j, e.information)

    def _session_pose(self, key: NodeKey) -> np.ndarray:
        """Pose in the node's session frame (map frame via the anchor for anchored sessions)."""
        st = self._session(key.session)
        if not st.anchored:
            return st.local[key.index]
        T = self.pose(key)
        return T if key.session == 0 else np.linalg.inv(self.session_anchor(key.session)) @ T

    def add_place_constraint(self, c: PlaceConstraint) -> bool:
        """Add a place match; returns False if chi2 gating rejected it (it is then not in the graph).

        Verified (c.T_i_j given): robust between factor with c.information. Appearance-only: robust
        position-only factor with c.position_sigma_m. Kernel: c.kernel / c.kernel_param."""
        import gtsam

        for k in (c.i, c.j):
            if not self.has_node(k):
                raise KeyError(f"place constraint: node {k} does not exist")
        ki, kj = node_key(c.i), node_key(c.j)
        if c.T_i_j is not None:
            T = F.check_pose(c.T_i_j, f"place constraint {c.i}->{c.j}")
            base = F.gaussian(c.information, self._weak_info, f"place constraint information {c.i}->{c.j}")
            plain = gtsam.BetweenFactorPose3(ki, kj, F.to_pose3(T), base)
            f = gtsam.BetweenFactorPose3(ki, kj, F.to_pose3(T), F.robust(base, c.kernel, c.kernel_param))
            kind = "place"
        else:
            if c.position_sigma_m <= 0:
                raise ValueError(f"place constraint {c.i}->{c.j}: position_sigma_m must be > 0")
            base = gtsam.noiseModel.Isotropic.Sigma(3, c.position_sigma_m)
            plain = F.position_between_factor(ki, kj, base)
            f = F.position_between_factor(ki, kj, F.robust(base, c.kernel, c.kernel_param))
            kind = "place_position"
        pending = frozenset(s for s in (c.i.session, c.j.session) if not self._sessions[s].anchored)
        if not pending and self.params.place_gating == "chi2" and not passes_gate(self, c):
            log.debug("place constraint %s->%s rejected by chi2 gating", c.i, c.j)
            self._gated_since_update += 1
            return False
        self._place.append(c)
        self._add_record(FactorRecord(kind, f, plain, pending, place_index=len(self._place) - 1))
        if len(pending) == 1 and c.T_i_j is not None and self.params.anchor_min_votes is not None:
            self._vote(c, next(iter(pending)))
        return True

    def add_gps(self, m: GpsMeasurement, kernel_param: float = 1.345) -> None:
        """A map-frame position (3,) with sigma (3,) m on node m.key; robust (m.kernel, default Huber)."""
        import gtsam

        if not self.has_node(m.key):
            raise KeyError(f"GPS measurement: node {m.key} does not exist")
        pos = np.asarray(m.position, dtype=np.float64).reshape(-1)
        sig = np.asarray(m.sigma, dtype=np.float64).reshape(-1)
        if pos.shape != (3,) or sig.shape != (3,) or np.any(sig <= 0) or not np.all(np.isfinite(pos)):
            raise ValueError(f"GPS measurement on {m.key}: need finite position (3,) and sigma (3,) > 0")
        base = gtsam.noiseModel.Diagonal.Sigmas(sig)
        plain = gtsam.GPSFactor(node_key(m.key), pos, base)
        f = gtsam.GPSFactor(node_key(m.key), pos, F.robust(base, m.kernel, kernel_param))
        pending = frozenset() if self._sessions[m.key.session].anchored else frozenset({m.key.session})
        if m.key.session == 0:
            self._has_gps_on_map = True
        self._add_record(FactorRecord("gps", f, plain, pending))
        if pending and self.params.anchor_min_votes is not None:
            self._gps_vote(m.key.session, m.key.index, pos)

    def add_attitude(self, key: NodeKey, up_world: np.ndarray, up_body: np.ndarray, sigma_rad: float) -> None:
        """A level prior on node ``key``: its body direction ``up_body`` (3,) points along the world's
        ``up_world`` (3,) within ``sigma_rad`` (GTSAM's AttitudeFactor, 2 dof: tilt only, heading
        free). A ground vehicle's gravity: what GPS positions cannot see along a straight road
        (the roll about it). Waits, like GPS, until the node's session is anchored."""
        import gtsam

        if not self.has_node(key):
            raise KeyError(f"attitude prior: node {key} does not exist")
        if not (np.isfinite(sigma_rad) and sigma_rad > 0):
            raise ValueError(f"attitude prior on {key}: sigma must be > 0, got {sigma_rad}")
        model = gtsam.noiseModel.Isotropic.Sigma(2, float(sigma_rad))
        f = gtsam.AttitudeFactorPose3(node_key(key), gtsam.Unit3(np.asarray(up_world, np.float64)), model,
                                      gtsam.Unit3(np.asarray(up_body, np.float64)))
        pending = frozenset() if self._sessions[key.session].anchored else frozenset({key.session})
        self._add_record(FactorRecord("attitude", f, f, pending))

    def _add_record(self, rec: FactorRecord) -> None:
        self.records.append(rec)
        if not rec.waits_on:
            self._queue.append(rec)

    # ---------------------------------------------------------------- solving
    def update(self, extra_iterations: int = 0) -> UpdateStats:
        """Give the queued factors and new values to iSAM2, plus ``extra_iterations`` more iSAM2 steps
        with forced relinearization (use them after a big change such as a loop closure or a
        session joining; a plain update relinearizes only every ``relinearize_skip`` calls)."""
        import gtsam

        self._maybe_gauge_prior()
        graph = gtsam.NonlinearFactorGraph()
        used: set[int] = set()
        for rec in self._queue:
            graph.add(rec.factor)
            used.update(int(k) for k in rec.factor.keys())
        values = gtsam.Values()
        new_keys = [k for k in used if k not in self._in_isam]
        for k in new_keys:
            if k not in self._new_values:
                raise RuntimeError(f"internal: no initial value for key {k}")
            values.insert(k, F.to_pose3(self._new_values[k]))
        t0 = time.perf_counter()
        try:
            res = self._isam.update(graph, values)
        except RuntimeError as exc:  # e.g. gtsam's IndeterminantLinearSystemException
            first = " ".join(str(exc).split())[:160]
            raise BackendError(f"iSAM2 update failed: {first}... Is every node tied to a prior, GPS or the map?") from exc
        for k in new_keys:
            del self._new_values[k]
        relin = res.getVariablesRelinearized()
        if extra_iterations:
            up = gtsam.ISAM2UpdateParams()
            up.force_relinearize = True  # relinearize now, whatever relinearize_skip says
            for _ in range(extra_iterations):
                relin += self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), up).getVariablesRelinearized()
        seconds = time.perf_counter() - t0 + self._flushed_seconds
        self._flushed_seconds = 0.0
        for rec in self._queue:
            rec.inserted = True
        n_new = len(self._queue)
        self._queue = []
        self._in_isam.update(new_keys)
        self._estimate = None
        gated, self._gated_since_update = self._gated_since_update, 0
        return UpdateStats(seconds, n_new, len(new_keys), relin, 1 + extra_iterations, gated)

    def _flush(self) -> None:
        """Run the pending update now (for gating); its time is reported by the next update()."""
        self._flushed_seconds += self.update().seconds

    def _maybe_gauge_prior(self) -> None:
        if self._prior_on_map or not self.params.auto_gauge_prior or not self._nodes[0]:
            return
        first = NodeKey(0, min(self._nodes[0]))
        if self._has_gps_on_map:
            info = F.sigmas_information(1.0, self.params.gauge_sigma)
        else:
            info = self._fixed_info
        log.debug("gauge prior on %s", first)
        self._add_prior_factor(first, self.pose(first), info, robust_kernel=None)

    def optimize_batch(self, method: str = "lm") -> BatchStats:
        """Batch-optimise every inserted and queued factor ("lm": Levenberg-Marquardt with the robust
        kernels; "gnc": GncLMOptimizer with truncated least squares on the place/GPS factors, the
        rest known inliers). iSAM2 is then rebuilt at the result (GNC outliers left out)."""
        from backend.batch import run_batch

        return run_batch(self, method)

    # ---------------------------------------------------------------- queries
    def _value(self, k: int) -> np.ndarray:
        if k in self._in_isam:
            if self._estimate is not None:
                return F.from_pose3(self._estimate.atPose3(k))
            return F.from_pose3(self._isam.calculateEstimatePose3(k))  # one variable: no full solve
        if k in self._new_values:
            return self._new_values[k].copy()
        raise KeyError(f"key {k} has no value")

    def pose(self, key: NodeKey) -> np.ndarray:
        """Current map-frame estimate T_map_node (4, 4) (pending sessions: guess @ T_session_node)."""
        st = self._session(key.session)
        if not self.has_node(key):
            raise KeyError(f"node {key} does not exist")
        if not st.anchored:
            return st.guess @ st.local[key.index]
        return self._value(node_key(key))

    def trajectory(self, session: int = 0) -> SessionTrajectory:
        idx = self.keys(session)
        if self._estimate is None and self._in_isam:
            self._estimate = self._isam.calculateEstimate()  # all at once; dropped at the next update
        poses = np.array([self.pose(NodeKey(session, i)) for i in idx]).reshape(-1, 4, 4)
        return SessionTrajectory(idx, poses)

    def keys(self, session: int = 0) -> list[int]:
        """Sorted node indices of a session."""
        self._session(session)
        return sorted(self._nodes[session])

    def marginal_covariance(self, key: NodeKey) -> np.ndarray:
        """(6, 6) marginal covariance in (rx, ry, rz, tx, ty, tz), body frame; call update() first."""
        k = node_key(key)
        if k not in self._in_isam:
            raise KeyError(f"node {key} is not solved yet: call update() first")
        return np.asarray(self._isam.marginalCovariance(k))

    @property
    def num_factors(self) -> int:
        """Factors added (inserted, queued, or waiting for their session's anchor; not rejected)."""
        return sum(1 for r in self.records if not r.rejected)

    def place_constraints(self) -> list[PlaceConstraint]:
        return list(self._place)

    def rejected_place_constraints(self) -> list[int]:
        return [r.place_index for r in self.records if r.rejected and r.place_index is not None]
