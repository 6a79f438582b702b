"""The localization session's per-frame loop: odometry, place recognition, gating, iSAM2, and the
relocalization state machine.

States: LOST (no map-frame estimate; the session's frame is unknown) and TRACKING.
  LOST -> TRACKING: the last ``consistency_window`` frames all have a confident place match and
    one rigid motion maps their odometry onto their places (``relocalize.fit_anchor``); that
    motion anchors the session in the backend (verified matches refine it), and the matches go in
    as constraints.
  TRACKING: each match is gated against the prediction (``gate_m``), verified where images allow,
    and added as a robust constraint (verified relative pose, or position-only).
  TRACKING -> LOST: ``lost_after_odometry_failures`` failed odometry steps in a row, or
    ``lost_after_rejections`` consecutive matches that agree with each other but not with the
    estimate (the estimate is wrong), or ``lost_after_distance_m`` travelled with no accepted
    match. A new backend session then starts at the current frame, unanchored.
The system *claims* to be localized while TRACKING.
Window positions for the recognizer come from the current estimate (map frame when tracking, the
odometry chain when lost), never from ground truth unless ``place_recognition.positions`` says so.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from backend.types import NodeKey, PlaceConstraint, RobustKernel
from frontend.base import OdometryStep
from loop_closure.base import PlaceMatch, QueryWindow
from slam.pipeline.adapters import planar_positions
from slam.pipeline.outputs import PlaceMatchRecord
from slam.pipeline.relocalize import fit_anchor
from slam.pipeline.settings import EffectiveConfig

log = logging.getLogger(__name__)


class State(str, Enum):
    lost = "lost"
    tracking = "tracking"


@dataclass
class FrameOutcome:
    """What the loop decided for one frame."""

    index: int
    state: State
    session: int
    match: PlaceMatch | None
    record: PlaceMatchRecord | None
    pose: np.ndarray | None  # online map-frame pose (None while lost)
    claimed: bool = False  # the system claims to be localized (tracking and confident)
    sigma_m: float = float("inf")  # marginal position sigma of the online pose


@dataclass
class _Candidate:
    k: int
    ref: int
    score: float


@dataclass
class LocalizerStats:
    relocalizations: int = 0
    losses: int = 0
    accepted: int = 0
    verified: int = 0
    rejected: int = 0
    events: list[str] = field(default_factory=list)


class Localizer:
    """Feeds one query traversal, frame by frame, into a pose graph against a fixed map.

    map_poses: (N, 4, 4) map-frame poses of the reference places; recognizer: fitted on the map;
    axes: the map's ground-plane axes; verifier: ``verify.Verifier`` or None; ref_frame(r): the
    reference Frame r (images for verification); positions_abs: (M, 2) absolute position input for
    the query (``gt`` / ``gps:SIGMA`` modes) or None (use the estimate).
    """

    def __init__(self, cfg: EffectiveConfig, map_poses: np.ndarray, recognizer, axes: tuple[int, int],
                 verifier=None, ref_frame=None, positions_abs: np.ndarray | None = None) -> None:
        from backend.graph import PoseGraph
        from backend.types import PoseGraphParams

        self.cfg = cfg
        self.s = cfg.session
        self.b = cfg.slam.backend
        self.map_poses = np.asarray(map_poses, dtype=np.float64)
        self.rec = recognizer
        self.ds = int(getattr(recognizer, "ds", cfg.slam.place_recognition.ds))
        self.axes = axes
        self.verifier = verifier
        self.ref_frame = ref_frame
        self.positions_abs = positions_abs
        self.uses_positions = self._uses_positions(recognizer)
        extra = {k: v for k, v in self.b.params.items() if k in PoseGraphParams.__dataclass_fields__}
        # fixed_sigma 1e-3: the backend's default 1e-6 makes iSAM2 report an indeterminate system
        # next to 5 m place constraints (conditioning); 1 mm / 1 mrad is still "fixed" here
        self.graph = PoseGraph(PoseGraphParams(**{"fixed_map": True, "fixed_sigma": 1e-3,
                                                  "place_gating": self.s.place_gating, **extra}))
        self.min_score = self.s.min_score if self.s.min_score is not None else cfg.slam.place_recognition.min_score
        self.session = 0
        self.state = State.lost
        self.local: list[np.ndarray] = []  # T_session_k of every frame (its own session's frame)
        self.session_of: list[int] = []
        self.desc: list[np.ndarray] = []
        # the matches of the last 2W frames (gaps allowed: outliers are removed by the fit)
        self.cands: deque[_Candidate] = deque(maxlen=max(1, 2 * self.s.consistency_window))
        self.contra: deque[_Candidate] = deque(maxlen=max(1, 2 * self.s.consistency_window))
        self.odo_failures = 0
        self.rejections = 0
        self.dist_since_accept = 0.0
        self.frames_since_accept = 0
        self.last_sigma = 0.0
        self.R_guess = np.eye(3)
        self.stats = LocalizerStats()
        self._new_session(first=True)

    @staticmethod
    def _uses_positions(rec) -> bool:
        s = getattr(rec, "settings", None)
        return s is not None and getattr(s, "position_frame", None) is not None

    # ------------------------------------------------------------------ sessions
    def _new_session(self, first: bool = False) -> None:
        self.session += 1
        self.graph.add_session_anchor(self.session)
        self.state = State.lost
        self.cands.clear()
        self.contra.clear()
        self.rejections = 0
        self.odo_failures = 0
        if not first:
            self.stats.losses += 1
        self._session_start = len(self.local)

    def _ensure_map_node(self, r: int) -> NodeKey:
        key = NodeKey(0, int(r))
        if not self.graph.has_node(key):
            self.graph.add_node(key, self.map_poses[r])
        return key

    # ------------------------------------------------------------------ per frame
    def step(self, k: int, timestamp: float, odo: OdometryStep | None, descriptor: np.ndarray) -> FrameOutcome:
        """Process frame k: ``odo`` is its body-frame step from frame k-1 (None for the first frame)."""
        self._add_odometry(k, odo)
        self.desc.append(np.asarray(descriptor, dtype=np.float32))
        match = self._recognize(k)
        record = None
        if match is not None:
            record = PlaceMatchRecord(k, float(timestamp), match.ref_idx, match.score, False, False, "")
            self._handle_match(k, match, record)
        self._check_loss(k)
        self.graph.update()
        pose = self.graph.pose(NodeKey(self.session, k)) if self.state is State.tracking else None
        sigma = self._position_sigma(k) if pose is not None else float("inf")
        self.last_sigma = sigma if np.isfinite(sigma) else self.last_sigma
        return FrameOutcome(k, self.state, self.session, match, record, pose, sigma <= self.s.claim_sigma_m, sigma)

    def _position_sigma(self, k: int) -> float:
        """sqrt of the largest eigenvalue of the frame's marginal position covariance (m)."""
        try:
            cov = self.graph.marginal_covariance(NodeKey(self.session, k))
        except (KeyError, RuntimeError):
            return float("inf")
        return float(np.sqrt(max(np.linalg.eigvalsh(cov[3:, 3:]).max(), 0.0)))

    def _add_odometry(self, k: int, odo: OdometryStep | None) -> None:
        if odo is None:
            key = NodeKey(self.session, k)
            self.local.append(np.eye(4))
            self.session_of.append(self.session)
            self.graph.add_node(key, np.eye(4))
            return
        T = np.asarray(odo.T_prev_curr, dtype=np.float64)
        if odo.ok:
            self.odo_failures = 0
        else:
            self.odo_failures += 1
        self.frames_since_accept += 1
        n_fail = self.s.lost_after_odometry_failures
        # odometry gaps bridged by accepted place matches are not a loss: the map holds the pose
        if self.odo_failures >= n_fail and self.frames_since_accept >= n_fail and self.state is State.tracking:
            self._lose(k, f"{self.odo_failures} odometry failures in a row")
        key = NodeKey(self.session, k)  # after a loss: the new session
        prev = self.local[-1]
        cur = prev @ T
        self.local.append(cur)
        self.session_of.append(self.session)
        self.dist_since_accept += float(np.linalg.norm(T[:3, 3]))
        if self.session_of[k - 1] != self.session:
            # first frame of a new session: no odometry edge across the loss (it is not trusted)
            self.graph.add_node(key, cur)
            return
        info = np.asarray(odo.information, dtype=np.float64) if odo.ok else np.zeros((6, 6))
        if not np.any(info):
            s = self.s
            info = np.diag([s.fallback_rot_sigma_rad**-2] * 3 + [s.fallback_trans_sigma_m**-2] * 3)
        # a floor of (1 rad, 100 m): a direction the source does not observe (e.g. the heading of a
        # standing train from GPS) must not make the system indeterminate
        info = info + np.diag([1.0] * 3 + [1e-4] * 3)
        self.graph.add_odometry(NodeKey(self.session, k - 1), key, T, info)

    def _window_positions(self, lo: int, k: int) -> np.ndarray | None:
        if not self.uses_positions:
            return None
        if self.positions_abs is not None:
            return self.positions_abs[lo : k + 1].astype(np.float32)
        poses = []
        for i in range(lo, k + 1):
            if self.state is State.tracking and self.session_of[i] == self.session:
                poses.append(self.graph.pose(NodeKey(self.session, i)))
            else:  # the odometry chain, turned by the latest rotation guess (only relative motion is used)
                T = self.local[i].copy()
                T[:3, :3] = self.R_guess @ T[:3, :3]
                T[:3, 3] = self.R_guess @ T[:3, 3]
                poses.append(T)
        return planar_positions(np.stack(poses), self.axes)

    def _recognize(self, k: int) -> PlaceMatch | None:
        lo = max(0, k - self.ds + 1)
        window = QueryWindow(np.stack(self.desc[lo : k + 1]), self._window_positions(lo, k), k)
        return self.rec.query(window)

    # ------------------------------------------------------------------ gating
    def _handle_match(self, k: int, m: PlaceMatch, rec: PlaceMatchRecord) -> None:
        r = m.ref_idx
        self.R_guess = self.map_poses[r, :3, :3] @ self.local[k][:3, :3].T
        if m.score < self.min_score:
            rec.reason = "low score"
            return
        if self.state is State.lost:
            self._try_relocalize(k, m, rec)
        else:
            self._track(k, m, rec)

    def _consistent(self, cands) -> object | None:
        """fit_anchor over the recent candidates after greedy outlier removal: the worst-fitting
        match is dropped until the rms is below ``consistency_m``; consistent when at least
        ``consistency_window`` matches of this session remain and they span some distance."""
        W = self.s.consistency_window
        pool = [c for c in cands if self.session_of[c.k] == self.session]
        while len(pool) >= W:
            ks = [c.k for c in pool]
            local = np.stack([self.local[i] for i in ks])
            fit = fit_anchor(local, self.map_poses[[c.ref for c in pool]], self.axes)
            if fit.rms_m <= self.s.consistency_m:
                return fit if (W == 1 or fit.span_m >= 2.0) else None
            pred = (fit.T_map_session[:3, :3] @ local[:, :3, 3].T).T + fit.T_map_session[:3, 3]
            a, b = self.axes
            res = np.linalg.norm(pred[:, [a, b]] - self.map_poses[[c.ref for c in pool]][:, [a, b], 3], axis=1)
            pool.pop(int(np.argmax(res)))
        return None

    def _try_relocalize(self, k: int, m: PlaceMatch, rec: PlaceMatchRecord) -> None:
        self.cands.append(_Candidate(k, m.ref_idx, m.score))
        fit = self._consistent(self.cands)
        if fit is None:
            rec.reason = "lost: waiting for consistent matches"
            return
        T_anchor = fit.T_map_session
        verified = self._verify(k, m.ref_idx)
        if verified is not None:
            T_v = self.map_poses[m.ref_idx] @ np.linalg.inv(verified) @ np.linalg.inv(self.local[k])
            D = np.linalg.inv(T_anchor) @ T_v
            ang = np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1)))
            if np.linalg.norm(D[:3, 3]) < self.s.gate_m and ang < 20.0:
                T_anchor = T_v  # the verified pose is finer than the fit of place positions
        s = self.s
        # a weak prior on the anchor at the fit: position-only matches along a straight road leave
        # the roll about it unobservable; this keeps the system well posed without pinning it
        weak = np.diag([s.anchor_prior_rot_sigma_rad**-2] * 3 + [s.anchor_prior_trans_sigma_m**-2] * 3)
        self.graph.anchor_session(self.session, T_anchor, weak)
        self.state = State.tracking
        self.stats.relocalizations += 1
        self.stats.events.append(f"frame {k}: relocalized (session {self.session}, fit rms {fit.rms_m:.2f} m)")
        log.info("frame %d: relocalized in session %d (fit rms %.2f m over %d matches)", k, self.session, fit.rms_m, fit.n)
        T_inv = np.linalg.inv(fit.T_map_session)
        for c in list(self.cands)[:-1]:
            # only the matches the anchor explains (the fit dropped the others)
            p_local = T_inv @ self.map_poses[c.ref]
            if np.linalg.norm(p_local[:3, 3] - self.local[c.k][:3, 3]) <= 2.0 * self.s.consistency_m:
                self._add_constraint(c.k, c.ref, None, c.score)
        self._add_constraint(k, m.ref_idx, verified, m.score)
        rec.accepted, rec.verified, rec.reason = True, verified is not None, "relocalized"
        self.cands.clear()
        self.dist_since_accept = 0.0

    def _track(self, k: int, m: PlaceMatch, rec: PlaceMatchRecord) -> None:
        pred = self.graph.pose(NodeKey(self.session, k))
        d = float(np.linalg.norm(pred[:3, 3] - self.map_poses[m.ref_idx, :3, 3]))
        gate = max(self.s.gate_m, self.s.gate_sigmas * self.last_sigma)
        if d > gate:
            rec.reason = f"gated: {d:.1f} m from the estimate"
            self.stats.rejected += 1
            self.contra.append(_Candidate(k, m.ref_idx, m.score))
            if self._consistent(self.contra) is not None:
                self.rejections += 1
            return
        verified = self._verify(k, m.ref_idx) if self.stats.accepted % max(1, self.s.verify_every) == 0 else None
        if not self._add_constraint(k, m.ref_idx, verified, m.score):
            rec.reason = "rejected by the chi2 gate"
            self.stats.rejected += 1
            self.contra.append(_Candidate(k, m.ref_idx, m.score))
            if self._consistent(self.contra) is not None:
                self.rejections += 1
            return
        self.contra.clear()
        self.rejections = 0
        rec.accepted, rec.verified, rec.reason = True, verified is not None, "verified" if verified is not None else "gated in"
        self.dist_since_accept = 0.0

    def _verify(self, k: int, r: int) -> np.ndarray | None:
        """T_query_ref (body frame) from geometric verification, or None."""
        if self.verifier is None or self.ref_frame is None or self._query_frame is None:
            return None
        res = self.verifier.verify(self._query_frame, self.ref_frame(r))
        return None if res is None else res.T_query_ref

    def _add_constraint(self, k: int, r: int, T_q_r: np.ndarray | None, score: float) -> bool:
        """Into the graph; False when the backend's chi2 gate rejects it."""
        b, s = self.b, self.s
        info = self._verified_info()
        T = T_q_r
        if T is None and s.appearance_constraint == "pose":
            T = np.eye(4)  # at the place, facing its way; loose in rotation, place_position_sigma_m in position
            info = np.diag([np.radians(s.appearance_rot_sigma_deg) ** -2] * 3 + [b.place_position_sigma_m**-2] * 3)
        elif s.appearance_constraint not in ("pose", "position"):
            from slam.errors import ConfigError

            raise ConfigError(f"session.appearance_constraint must be pose or position, got {s.appearance_constraint!r}")
        c = PlaceConstraint(NodeKey(self.session, k), self._ensure_map_node(r), T, info,
                            b.place_position_sigma_m, RobustKernel(b.kernel), b.kernel_param, float(score))
        if self.graph.add_place_constraint(c):
            self.frames_since_accept = 0
            self.stats.accepted += 1
            self.stats.verified += int(T_q_r is not None)
            return True
        return False

    def _verified_info(self) -> np.ndarray:
        s = self.s
        return np.diag([np.radians(s.verified_sigma_deg) ** -2] * 3 + [s.verified_sigma_m**-2] * 3)

    # ------------------------------------------------------------------ loss
    def _check_loss(self, k: int) -> None:
        if self.state is not State.tracking:
            return
        if self.rejections >= self.s.lost_after_rejections:
            self._lose(k, f"{self.rejections} consistent matches contradict the estimate")
        elif self.dist_since_accept > self.s.lost_after_distance_m:
            self._lose(k, f"{self.dist_since_accept:.0f} m without an accepted place match")

    def _lose(self, k: int, why: str) -> None:
        log.info("frame %d: tracking lost (%s)", k, why)
        self.stats.events.append(f"frame {k}: lost ({why})")
        self.dist_since_accept = 0.0
        self._new_session()

    # the frame being processed, for verification (set by the session loop)
    _query_frame = None

    def set_frame(self, frame) -> None:
        self._query_frame = frame

    # ------------------------------------------------------------------ results
    def final_poses(self) -> np.ndarray:
        """(M, 4, 4) smoothed map-frame pose of every frame (NaN for frames of never-anchored sessions)."""
        out = np.full((len(self.local), 4, 4), np.nan)
        for s in range(1, self.session + 1):
            if not self.graph.is_anchored(s):
                continue
            idx, poses = self.graph.trajectory(s)
            out[idx] = poses
        return out
