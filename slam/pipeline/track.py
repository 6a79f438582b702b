"""The localization session's state: its pose graph against the fixed map and its odometry chain.

``Track`` is what the per-frame loop (``localization.Localizer``) and the match policy
(``reacquire.MatchPolicy``) share. The policy reads it (the chain, the prediction, the state) and
changes it only through its two actions: ``anchor`` (join the session to the map: the one place a
session is joined; the backend's own voting is off for these sessions) and ``add_constraint``.
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from backend.types import NodeKey, PlaceConstraint, PoseGraphParams, RobustKernel
from frontend.base import information_from_sigmas
from slam.pipeline.settings import EffectiveConfig

# iSAM2's prior on the fixed map places: the backend's default 1e-6 makes iSAM2 report an
# indeterminate system next to 5 m place constraints (conditioning); 1 mm / 1 mrad is still fixed
MAP_FIXED_SIGMA = 1e-3
# a floor of (1 rad, 100 m) on every odometry edge: a direction the source does not observe (the
# heading of a standing train from GPS) must not make the system indeterminate
ODOMETRY_INFO_FLOOR = np.diag([1.0] * 3 + [1e-4] * 3)


class State(str, Enum):
    lost = "lost"
    tracking = "tracking"


class Track:
    """The pose graph of the session's frames against the map, and the odometry chain.

    ``local[k]``: T_chain_k (the chain of every frame since the start); ``session_of[k]``: the
    backend session of frame k (a new one after every loss); ``session_origin``: the chain pose of
    the current session's first frame (the graph's session frame starts there).
    """

    def __init__(self, cfg: EffectiveConfig, map_poses: np.ndarray, axes: tuple[int, int]) -> None:
        from backend.graph import PoseGraph

        b = cfg.slam.backend
        extra = {k: v for k, v in b.params.items() if k in PoseGraphParams.__dataclass_fields__}
        # anchor_min_votes None: the session, not the backend's vote, decides when it joins the map
        self.graph = PoseGraph(PoseGraphParams(**{"fixed_map": True, "fixed_sigma": MAP_FIXED_SIGMA,
                                                  "place_gating": cfg.session.tracking.place_gating,
                                                  "anchor_min_votes": None, **extra}))
        self.backend = b
        self.reloc = cfg.session.relocalization  # its anchor_prior_* (anchor)
        self.map_poses = np.asarray(map_poses, dtype=np.float64)
        self.axes = axes
        self.local: list[np.ndarray] = []
        self.session_of: list[int] = []
        self.session = 0
        self.state = State.lost
        self.session_origin = np.eye(4)
        # the level prior (backend.level_sigma_deg): the map's up (its third axis) and the body's up
        # as the map's poses hold it (the map was built under the same prior)
        from slam.pipeline.adapters import body_up

        self.up_world = np.eye(3)[3 - axes[0] - axes[1]]
        self.up_body = body_up(self.map_poses, axes)
        self.last_sigma = 0.0  # the latest finite marginal position sigma (m)
        self.last_sigma_deg = 0.0  # ... and heading sigma (deg)
        # while lost after an unsure (not a contradicted) estimate: ``dead_reckoning.DeadReckoning``
        self.dead_reckoned = None

    # ------------------------------------------------------------------ reading
    def in_session(self, k: int) -> bool:
        return self.session_of[k] == self.session

    def predicted(self, k: int) -> np.ndarray:
        """The current estimate of frame k in the map frame (tracking only)."""
        return self.graph.pose(NodeKey(self.session, k))

    def travelled(self, k: int, j: int) -> float:
        """Chain distance (m) between frames j and k."""
        return float(np.linalg.norm(self.local[k][:3, 3] - self.local[j][:3, 3]))

    # ------------------------------------------------------------------ the loop's writes
    def new_session(self) -> None:
        self.session += 1
        self.graph.add_session_anchor(self.session)
        self.state = State.lost
        self.last_sigma = self.last_sigma_deg = 0.0
        self.dead_reckoned = None

    def add_first(self) -> None:
        self.local.append(np.eye(4))
        self.session_of.append(self.session)
        self.graph.add_node(NodeKey(self.session, 0), np.eye(4))
        self._level(NodeKey(self.session, 0))

    def _level(self, key: NodeKey) -> None:
        if self.backend.level_sigma_deg is not None:
            self.graph.add_attitude(key, self.up_world, self.up_body, np.radians(self.backend.level_sigma_deg))

    def add_odometry(self, k: int, T: np.ndarray, info: np.ndarray) -> None:
        """Frame k after the body-frame step ``T`` from frame k-1, with its (6, 6) information."""
        cur = self.local[-1] @ T
        self.local.append(cur)
        self.session_of.append(self.session)
        key = NodeKey(self.session, k)
        if self.session_of[k - 1] != self.session:
            # first frame of a new session: no odometry edge across the loss (it is not trusted).
            # The session's graph frame starts here: an anchor far from its nodes (Nordland: 440
            # km of chain) turns a small rotation into a huge displacement, an ill-posed system
            self.session_origin = cur.copy()
            self.graph.add_node(key, np.eye(4))
            return self._level(key)
        self.graph.add_odometry(NodeKey(self.session, k - 1), key, T, info + ODOMETRY_INFO_FLOOR)
        self._level(key)

    # ------------------------------------------------------------------ the policy's actions
    def anchor(self, T_map_chain: np.ndarray, prior_info: np.ndarray | None = None) -> None:
        """Join the current session to the map: ``T_map_chain`` maps the odometry chain into the map.
        ``prior_info`` None: the weak prior of ``relocalization.anchor_prior_*`` (position-only
        matches along a straight road leave the roll about it unobservable)."""
        if prior_info is None:
            r = self.reloc
            prior_info = information_from_sigmas(r.anchor_prior_rot_sigma_rad, r.anchor_prior_trans_sigma_m)
        self.graph.anchor_session(self.session, T_map_chain @ self.session_origin, prior_info)
        self.state = State.tracking
        self.dead_reckoned = None

    def add_constraint(self, k: int, r: int, T_q_r: np.ndarray, info: np.ndarray, score: float) -> bool:
        """A place constraint frame k -> map place r; False when the backend's gate rejects it."""
        key = NodeKey(0, int(r))
        if not self.graph.has_node(key):
            self.graph.add_node(key, self.map_poses[r])
        b = self.backend
        c = PlaceConstraint(NodeKey(self.session, k), key, T_q_r, info, b.place_position_sigma_m,
                            RobustKernel(b.kernel), b.kernel_param, float(score))
        return bool(self.graph.add_place_constraint(c))

    def add_gps(self, k: int, fix, sigma_floor_m: float) -> None:
        """The query's own GPS fix of frame k as an absolute map-frame position (a map anchored to
        GPS lives in the GPS's frame); it waits in the backend until the session is anchored."""
        from slam.pipeline.adapters import gps_measurement

        self.graph.add_gps(gps_measurement(self.session, k, fix, sigma_floor_m))

    # ------------------------------------------------------------------ after the loop
    def final_poses(self) -> np.ndarray:
        """(M, 4, 4) smoothed map-frame pose of every frame (NaN for frames of never-anchored sessions)."""
        out = np.full((len(self.local), 4, 4), np.nan)
        for s in range(1, self.session + 1):
            if self.graph.is_anchored(s):
                idx, poses = self.graph.trajectory(s)
                out[idx] = poses
        return out
