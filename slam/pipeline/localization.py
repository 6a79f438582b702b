"""The localization session's per-frame loop: odometry, place recognition, gating, iSAM2, and the
relocalization state machine (the match -> constraint decisions are in ``reacquire``).

States: LOST (no map-frame estimate; the session's frame is unknown) and TRACKING.
  LOST -> TRACKING: ``consistency_window`` recent matches agree with one rigid motion of their
    odometry (``relocalize.consistent_anchor``), or ``consistency_window_verified`` agree with the
    anchor a verified match implies; that motion anchors the session in the backend, and the
    agreeing matches go in as constraints.
  TRACKING: each match is gated against the prediction (``gate_m``), verified where images allow,
    and added as a robust constraint (verified relative pose, or appearance-only); frames without
    an accepted match are verified against the nearest map place (``track_map_every``).
  TRACKING -> LOST: ``lost_after_odometry_failures`` failed odometry steps in a row, or
    ``lost_after_rejections`` consecutive matches that agree with each other but not with the
    estimate (the estimate is wrong), or ``lost_after_distance_m`` travelled with no accepted
    match. A new backend session then starts at the current frame, unanchored.
A failed odometry step is the source's constant-velocity guess with sigmas growing with the number
of failures in a row (``settings.fallback_information``), so the marginal covariance knows a gap.
The system *claims* to be localized while TRACKING and the marginal position and heading sigmas
are below ``claim_sigma_m`` / ``claim_sigma_deg``.
Window positions for the recognizer come from the current estimate (map frame when tracking, the
odometry chain when lost), never from ground truth unless ``place_recognition.positions`` says so.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from backend.types import NodeKey
from frontend.base import OdometryStep
from loop_closure.base import PlaceMatch, QueryWindow
from slam.pipeline.adapters import planar_positions
from slam.pipeline.outputs import PlaceMatchRecord
from slam.pipeline.reacquire import MatchHandling, State, _Candidate
from slam.pipeline.settings import EffectiveConfig, fallback_information

log = logging.getLogger(__name__)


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
    sigma_deg: float = float("inf")  # marginal heading sigma of the online pose


@dataclass
class LocalizerStats:
    relocalizations: int = 0
    losses: int = 0
    accepted: int = 0
    verified: int = 0
    rejected: int = 0
    map_tracked: int = 0  # verified constraints on the map place nearest to the estimate
    events: list[str] = field(default_factory=list)


class Localizer(MatchHandling):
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

        from slam.pipeline.scale import DEPTH_PER_SPACING, NO_DEPTH, SceneScale, place_spacing, resolve_scale, unresolved

        from slam.pipeline.timing import StageClock

        self.clock = StageClock()  # recognizer / verification / backend time (metrics.json stage_seconds)
        self.map_poses = np.asarray(map_poses, dtype=np.float64)
        if unresolved(cfg):
            # No measured scale given (a bare Localizer): the map's own place spacing, as for a
            # reference without a depth sensor. run_session passes the map's measured scale.
            sp = place_spacing(self.map_poses)
            cfg, derived = resolve_scale(cfg, SceneScale(DEPTH_PER_SPACING * sp, sp, NO_DEPTH))
            log.info("session gates from the map's place spacing %.3f m: %s", sp, derived)
        self.cfg = cfg
        self.s = cfg.session
        self.b = cfg.slam.backend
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
        # (k, T_map_session) implied by the recent verified matches while lost
        self._last_appearance: int | None = None  # frame of the last appearance-only constraint
        self._vanchors: deque[tuple[int, np.ndarray]] = deque(
            maxlen=max(1, 2 * self.s.consistency_window_verified, self.s.geometric_relocalization))
        self.odo_failures = 0
        self.rejections = 0
        self.dist_since_accept = 0.0
        self.frames_since_accept = 0
        self.last_sigma = 0.0
        self.R_guess = np.eye(3)
        self.session_origin = np.eye(4)  # T_chain_session: the chain pose of the session's first frame
        self._map_tree = None  # KD-tree of the map's ground-plane positions (map tracking)
        self._since_map_try = 0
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
        self._vanchors.clear()
        self.rejections = 0
        self.odo_failures = 0
        self.last_sigma = 0.0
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
        if self.state is State.tracking and self.s.track_map_every > 0 and not (record is not None and record.accepted):
            self._track_map(k, record)
        self._check_loss(k)
        with self.clock("backend"):
            self.graph.update()
            pose = self.graph.pose(NodeKey(self.session, k)) if self.state is State.tracking else None
            sigma, sigma_deg = self._marginal_sigmas(k) if pose is not None else (float("inf"), float("inf"))
        self.last_sigma = sigma if np.isfinite(sigma) else self.last_sigma
        claimed = sigma <= self.s.claim_sigma_m and sigma_deg <= self.s.claim_sigma_deg
        return FrameOutcome(k, self.state, self.session, match, record, pose, claimed, sigma, sigma_deg)

    def _marginal_sigmas(self, k: int) -> tuple[float, float]:
        """sqrt of the largest eigenvalue of the frame's marginal position covariance (m) and of its
        heading variance (deg; rotation about the map's up axis, the one place constraints leave
        loosest)."""
        try:
            cov = self.graph.marginal_covariance(NodeKey(self.session, k))
        except (KeyError, RuntimeError):
            return float("inf"), float("inf")
        sig = float(np.sqrt(max(np.linalg.eigvalsh(cov[3:, 3:]).max(), 0.0)))
        # body-frame rotation covariance -> map frame; the up axis is the one off the ground plane
        R = self.graph.pose(NodeKey(self.session, k))[:3, :3]
        up = 3 - self.axes[0] - self.axes[1]
        var_up = float(R[up] @ cov[:3, :3] @ R[up])
        return sig, float(np.degrees(np.sqrt(max(var_up, 0.0))))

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
            # first frame of a new session: no odometry edge across the loss (it is not trusted).
            # The session's graph frame starts here: an anchor far from its nodes (Nordland: 440
            # km of chain) turns a small rotation into a huge displacement, an ill-posed system
            self.session_origin = cur.copy()
            self.graph.add_node(key, np.eye(4))
            return
        info = np.asarray(odo.information, dtype=np.float64) if odo.ok else np.zeros((6, 6))
        if not np.any(info):
            info = fallback_information(self.s, self.odo_failures)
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
        with self.clock("recognizer"):
            return self.rec.query(window)

    # ------------------------------------------------------------------ loss
    def _check_loss(self, k: int) -> None:
        if self.state is not State.tracking:
            return
        if self.s.lost_after_rejections is not None and self.rejections >= self.s.lost_after_rejections:
            self._lose(k, f"{self.rejections} consistent matches contradict the estimate")
        elif self.dist_since_accept > self.s.lost_after_distance_m:
            self._lose(k, f"{self.dist_since_accept:.0f} m without an accepted place match")
        elif self.last_sigma > self.s.lost_above_sigma_m:
            # an estimate this unsure is none (and next to the fixed map it makes iSAM2 ill-posed)
            self._lose(k, f"marginal position sigma {self.last_sigma:.0f} m")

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
