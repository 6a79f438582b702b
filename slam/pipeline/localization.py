"""The localization session's per-frame loop. ``SessionLoop.step(frame)`` runs one frame through
the sensors and the ``Localizer``; ``SessionLoop.trace()`` hands the products over as one
``trace.LoopTrace``. ``Localizer.step``, given the frame's odometry step and descriptor:

  odometry edge (or a gap's constant-velocity guess) [-> the frame's own GPS fix, ``GpsJoin``]
  -> recognizer query over the last ds frames -> the match policy (``reacquire.MatchPolicy``:
  relocalize while LOST, gate / verify / constrain while TRACKING, the nearest map place without
  a match) -> the loss checks -> iSAM2 update, the online pose and its marginal sigmas -> claim.

TRACKING -> LOST after ``loss.after_odometry_failures`` failed steps in a row (unless matches
bridge them), ``loss.after_rejections`` self-consistent contradicting matches,
``loss.after_distance_m`` without an accepted match, or a position sigma above
``loss.above_sigma_m``; a new backend session then starts, unanchored. A failed step's sigmas grow
with the failures in a row (``settings.fallback_information``). The system *claims* a pose while
TRACKING with marginal sigmas below ``tracking.claim_sigma_m`` / ``_deg``. The recognizer's
window positions come from the estimate (the chain while lost), never from ground truth unless
``place_recognition.positions`` says so.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import asdict
from types import SimpleNamespace

import numpy as np

from backend.errors import BackendError
from backend.types import NodeKey
from frontend.base import OdometryStep
from loop_closure.base import PlaceMatch, QueryWindow
from slam.geometry import inverse
from slam.pipeline.adapters import planar_positions
from slam.pipeline.dead_reckoning import DeadReckoning
from slam.pipeline.metric_scale import OnlineScale
from slam.pipeline.outputs import PlaceMatchRecord
from slam.pipeline.reacquire import CANDIDATE_POOL, MatchPolicy
from slam.pipeline.relocalize import GpsJoin
from slam.pipeline.settings import EffectiveConfig, fallback_information
from slam.pipeline.trace import SCORE_ROWS_MAX, FrameOutcome, LoopTrace, stacked_rows
from slam.pipeline.timing import StageClock
from slam.pipeline.track import ODOMETRY_INFO_FLOOR, State, Track

log = logging.getLogger(__name__)


class Localizer:
    """Feeds one query traversal, frame by frame, into a pose graph against a fixed map.

    map_poses: (N, 4, 4) map-frame poses of the reference places; recognizer: fitted on the map;
    axes: the map's ground-plane axes; verifier: ``verify.Verifier`` or None; ref_frame(r): the
    reference Frame r (images for verification); positions_abs: (M, 2) absolute position input for
    the query (``gt`` / ``gps:SIGMA`` modes) or None (use the estimate).
    """

    def __init__(self, cfg: EffectiveConfig, map_poses: np.ndarray, recognizer, axes: tuple[int, int],
                 verifier=None, ref_frame=None, positions_abs: np.ndarray | None = None,
                 gps: dict | None = None, map_covariances: np.ndarray | None = None) -> None:
        from slam.pipeline.scale import resolve_from_spacing

        cfg = resolve_from_spacing(cfg, map_poses)  # a bare Localizer; the session passes the measured scale
        self.cfg, self.s = cfg, cfg.session
        self.clock = StageClock()  # recognizer / verification / backend time (metrics.json stage_seconds)
        self.track = Track(cfg, map_poses, axes)
        self.rec = recognizer
        self.ds = int(getattr(recognizer, "ds", cfg.slam.place_recognition.ds))
        # frames a live query of the recognizer needs (Delta's causal window, its sequence): at least ds
        self.window_frames = max(self.ds, int(getattr(recognizer, "live_frames", self.ds)))
        self.positions_abs = positions_abs
        self.uses_positions = getattr(getattr(recognizer, "settings", None), "position_frame", None) is not None
        tr = self.s.tracking
        min_score = tr.min_score if tr.min_score is not None else cfg.slam.place_recognition.min_score
        self.gps, self.gps_join = dict(gps or {}), GpsJoin(self.track.map_poses, axes)  # frame -> own GpsFix
        # With the query's own fixes in the graph, a verified pose and a fix are two absolute
        # measurements: the verified constraint carries the map pose's own uncertainty too (its
        # marginal in the map's graph), or a map that is itself GPS would override the fixes with
        # its own GPS errors. Without fixes the map frame is the reference: its common offset is
        # the gauge, and the constraints stay as verified.
        self.policy = MatchPolicy(self.s, self.track, min_score, verifier, ref_frame, self.clock,
                                  map_covariances if self.gps else None)
        self.desc: list[np.ndarray] = []
        self.positions: list[np.ndarray] = []  # the recognizer's position input of each frame
        # failed odometry steps in a row; travel and frames since the last accepted match; losses
        self.odo_failures, self.dist_since_accept, self.frames_since_accept, self.losses = 0, 0.0, 0, 0
        self.R_guess = np.eye(3)  # map <- chain rotation of the latest match (window positions while lost)
        self._last_step: tuple[np.ndarray, np.ndarray] | None = None  # (T, information) of the latest edge
        self.events = self.policy.stats.events  # one chronological log: relocalizations and losses
        self.metric = OnlineScale.for_session(cfg, self.gps)  # a borrowed scale: travel by the map too
        self.policy.map_travel = self.metric is not None
        self.score_rows = False  # windows ask for every place's score (SessionLoop: for its plot)
        self.track.new_session()

    local = property(lambda self: self.track.local, doc="T_chain_k of every frame (Track.local)")
    state = property(lambda self: self.track.state, doc="lost | tracking (Track.state)")

    @property
    def stats(self):
        """Counts of the run so far: ``MatchPolicy`` stats with the loop's losses (one namespace)."""
        return SimpleNamespace(**asdict(self.policy.stats), losses=self.losses)

    def final_poses(self) -> np.ndarray:
        return self.track.final_poses()

    # ------------------------------------------------------------------ per frame
    def step(self, k: int, timestamp: float, odo: OdometryStep | None, descriptor: np.ndarray,
             frame=None, ahead: PlaceMatch | None = None) -> FrameOutcome:
        """Frame k: ``odo`` its body-frame step from k-1 (None at frame 0); ``frame`` (images) for
        verification, or None; ``ahead``: its match from ``query_ahead``, else queried here."""
        t = self.track
        self._add_odometry(k, odo)
        self._add_gps(k)
        match = self._recognize(k, descriptor) if ahead is None else ahead
        self.desc.append(np.asarray(descriptor, dtype=np.float32))
        record = decision = None
        if match is not None:
            record = PlaceMatchRecord(k, float(timestamp), match.ref_idx, match.score, False, False, "")
            self.R_guess = t.map_poses[match.ref_idx, :3, :3] @ t.local[k][:3, :3].T
            decision = self.policy.on_match(k, match, frame)
            self._take(record, decision)
        if not (decision is not None and decision.accepted):
            extra = self.policy.on_unmatched(k, frame)
            if extra is not None and record is not None:
                record.reason += f"; {extra.reason}"
            self._take(None, extra)
        self._check_loss(k)
        with self.clock("backend"):
            t.graph.update()
            pose = t.predicted(k) if t.state is State.tracking else None
            sigma, sigma_deg = self._marginal_sigmas(k, pose) if pose is not None else (float("inf"), float("inf"))
        t.last_sigma = sigma if np.isfinite(sigma) else t.last_sigma
        t.last_sigma_deg = sigma_deg if np.isfinite(sigma_deg) else t.last_sigma_deg
        claimed = sigma <= self.s.tracking.claim_sigma_m and sigma_deg <= self.s.tracking.claim_sigma_deg
        return FrameOutcome(k, t.state, t.session, match, record, pose, claimed, sigma, sigma_deg)

    def _take(self, record: PlaceMatchRecord | None, d) -> None:
        """The policy's decision into the frame's record and the loop's counters."""
        if d is None:
            return
        if record is not None:
            record.accepted, record.verified, record.reason = d.accepted, d.verified, d.reason
        if d.accepted:
            self.dist_since_accept = 0.0
            self.frames_since_accept = 0

    def _marginal_sigmas(self, k: int, pose: np.ndarray) -> tuple[float, float]:
        """sqrt of the largest eigenvalue of the frame's marginal position covariance (m) and of its
        heading variance (deg; rotation about the map's up axis, the one place constraints leave
        loosest)."""
        t = self.track
        try:
            cov = t.graph.marginal_covariance(NodeKey(t.session, k))
        except (KeyError, RuntimeError):
            return float("inf"), float("inf")
        sig = float(np.sqrt(max(np.linalg.eigvalsh(cov[3:, 3:]).max(), 0.0)))
        # body-frame rotation covariance -> map frame; the up axis is the one off the ground plane
        R = pose[:3, :3]
        up = 3 - t.axes[0] - t.axes[1]
        var_up = float(R[up] @ cov[:3, :3] @ R[up])
        return sig, float(np.degrees(np.sqrt(max(var_up, 0.0))))

    def _add_odometry(self, k: int, odo: OdometryStep | None) -> None:
        if odo is None:
            return self.track.add_first()
        T, self.frames_since_accept = np.asarray(odo.T_prev_curr, dtype=np.float64), self.frames_since_accept + 1
        self.odo_failures = 0 if odo.ok else self.odo_failures + 1
        # odometry gaps bridged by accepted place matches are not a loss: the map holds the pose
        n = self.s.loss.after_odometry_failures
        if self.odo_failures >= n and self.frames_since_accept >= n and self.track.state is State.tracking:
            self._lose(k, f"{self.odo_failures} odometry failures in a row", keep_estimate=True)
        info = np.asarray(odo.information, dtype=np.float64) if odo.ok else np.zeros((6, 6))
        if self.metric is not None:  # a scale-free source: in metres by the session's GPS (a gap until known)
            T, info = self.metric.step(k, T, info) or (T, np.zeros((6, 6)))
        self.dist_since_accept += float(np.linalg.norm(T[:3, 3]))
        info = info if np.any(info) else fallback_information(self.s, max(1, self.odo_failures))
        self.track.add_odometry(k, T, info)
        self._last_step = (T, info + ODOMETRY_INFO_FLOOR)  # as the graph holds the edge
        dr = self.track.dead_reckoned
        if dr is not None:
            if dr.k == k - 1:
                dr.step(k, *self._last_step)
            else:  # frames come in order: never expected; said, not hidden (the gate it kept is gone)
                self.track.dead_reckoned = None
                msg = f"frame {k}: the dead-reckoned estimate dropped (it was at frame {dr.k}, not {k - 1})"
                self.events.append(msg)
                log.warning(msg)

    def _add_gps(self, k: int) -> None:
        """The frame's own fix: a factor of the session, and while lost the evidence ``GpsJoin``
        joins the session to the map by (through Track.anchor, as a match would)."""
        fix = self.gps.get(k)
        if fix is None:
            return
        how = self.gps_join.on_fix(k, fix, self.track, self.cfg)
        if how is not None:
            self.policy.stats.relocalizations += 1
            self.events.append(f"frame {k}: relocalized (session {self.track.session}, {how})")
            self.policy.reset()
        if self.track.state is State.tracking:
            # a fix of an anchored session holds its position in the map frame as an accepted match
            # does: the distance and frames "without an accepted match" start again (else a session
            # joined by GPS was lost in the same frame for the distance it travelled while lost,
            # and one held by its GPS every loss.after_distance_m)
            self.dist_since_accept, self.frames_since_accept = 0.0, 0

    def _window_positions(self, lo: int, k: int) -> np.ndarray | None:
        if not self.uses_positions:
            return None
        if self.positions_abs is not None:
            self.positions.append(self.positions_abs[k].astype(np.float32))
            return self.positions_abs[lo : k + 1].astype(np.float32)
        t = self.track
        poses = []
        inside = [t.state is State.tracking and t.in_session(i) for i in range(lo, k + 1)]
        if all(inside):
            poses = [t.predicted(i) for i in range(lo, k + 1)]
        elif inside[-1]:
            # a window across the session's start (the first ds - 1 frames after a relocalization):
            # the chain of all its frames carried into the map frame by the latest frame's estimate,
            # one rigid motion for the whole window (map poses for some frames and the chain for the
            # others put the jump between the two frames into the window's path)
            T_map_chain = t.predicted(k) @ inverse(t.local[k])
            poses = [T_map_chain @ t.local[i] for i in range(lo, k + 1)]
        else:
            for i in range(lo, k + 1):  # the odometry chain, turned by the latest rotation guess (only relative motion is used)
                T = t.local[i].copy()
                T[:3, :3] = self.R_guess @ T[:3, :3]
                T[:3, 3] = self.R_guess @ T[:3, 3]
                poses.append(T)
        pos = planar_positions(np.stack(poses), t.axes)
        self.positions.append(pos[-1])
        return pos

    def _window(self, k: int, descriptors: np.ndarray, positions: np.ndarray | None) -> QueryWindow:
        """Frame k's query window: descriptors (T, D) of its last frames, k's last (at most ds kept)."""
        v = self.s.relocalization.verify_candidates
        return QueryWindow(np.asarray(descriptors, np.float32)[-self.window_frames:], positions, k,
                           CANDIDATE_POOL * v if v > 1 else 1, self.score_rows)

    def query_ahead(self, k: int, descriptors: np.ndarray) -> PlaceMatch | None:
        """Frame k's match from descriptors alone, run beside the frame's odometry; changes no state.
        descriptors: (T, D) the window's frames, k's last (the caller's own history: the frames
        before k may not have been through ``step`` yet when the loop is pipelined)."""
        return self.rec.query(self._window(k, descriptors, None))

    def _recognize(self, k: int, descriptor: np.ndarray) -> PlaceMatch | None:
        lo = max(0, k - self.window_frames + 1)
        window = self._window(k, np.stack([*self.desc[lo:k], np.asarray(descriptor, np.float32)]),
                              self._window_positions(lo, k))
        with self.clock("recognizer"):
            return self.rec.query(window)

    # ------------------------------------------------------------------ loss
    def _check_loss(self, k: int) -> None:
        if self.track.state is not State.tracking:
            return
        loss = self.s.loss
        if loss.after_rejections is not None and self.policy.rejections >= loss.after_rejections:
            # the estimate itself was contradicted: nothing of it is kept
            self._lose(k, f"{self.policy.rejections} consistent matches contradict the estimate")
        elif self.dist_since_accept > loss.after_distance_m:
            self._lose(k, f"{self.dist_since_accept:.0f} m without an accepted place match", keep_estimate=True)
        elif self.track.last_sigma > loss.above_sigma_m:
            # an estimate this unsure is none (and next to the fixed map it makes iSAM2 ill-posed)
            self._lose(k, f"marginal position sigma {self.track.last_sigma:.0f} m", keep_estimate=True)

    def _lose(self, k: int, why: str, keep_estimate: bool = False) -> None:
        """Tracking -> lost at frame k. ``keep_estimate``: the estimate was unsure; unless matches
        contradicted it since the last accepted one, it goes on by dead reckoning
        (``Track.dead_reckoned``) and gates the relocalization."""
        log.info("frame %d: tracking lost (%s)", k, why)
        self.events.append(f"frame {k}: lost ({why})")
        self.losses += 1
        self.dist_since_accept = 0.0
        # odo_failures is kept: a gap's steps stay as unsure after the loss as its length says (it
        # restarts at the next good step); reset here, the loss frame's step got the first guess's sigma
        # an estimate that self-consistent matches contradicted since the last accepted one is
        # suspect (scattered contradictions are aliasing: Nordland has them before every loss)
        keep = keep_estimate and self.s.loss.keep_estimate and self.policy.rejections == 0
        dr = self._dead_reckoning(k) if keep else None
        self.track.new_session()
        self.track.dead_reckoned = dr
        self.policy.reset()

    def _dead_reckoning(self, k: int) -> DeadReckoning | None:
        """The estimate from the last updated frame (k - 1; frame k's node may not be in the
        graph's estimate yet), stepped to the chain's latest frame."""
        t, k0 = self.track, k - 1
        if k0 < 0 or not t.in_session(k0):
            return None
        try:
            pose, cov = t.predicted(k0), t.graph.marginal_covariance(NodeKey(t.session, k0))
        except (KeyError, RuntimeError, BackendError):
            return None
        dr = DeadReckoning(k0, pose, cov, t.local[k0], t.axes, t.up_world)
        if len(t.local) > k and self._last_step is not None:
            dr.step(k, *self._last_step)
        return dr


class SessionLoop:
    """One query traversal through odometry, the descriptor and the ``Localizer``, frame by frame.

    ``odometry``: ``odometry.OnlineOdometry``; ``descriptor``: the map's descriptor; ``place_image``:
    frame -> the image the descriptor reads. ``step(frame)`` processes the next frame;
    ``trace()`` returns everything the loop produced.

    Threads (each one in frame order, so every decision is the one a plain loop makes): the
    recognizer without position input runs beside the frame's odometry (``parallel``), and with
    ``pipelined`` the localizer (verification, the graph) takes frame k in its own thread while
    the caller's thread goes on to frame k + 1's odometry: ``submit(frame)`` returns a future of
    the frame's outcome. The odometry never reads the localizer's state, and the recognizer's
    windows come from this loop's own descriptor history, so neither waits for the localizer.
    """

    def __init__(self, localizer: Localizer, odometry, descriptor, place_image, frames: int,
                 parallel: bool = True, pipelined: bool = False) -> None:
        self.loc, self.odo, self.descriptor, self.place_image = localizer, odometry, descriptor, place_image
        # the caller's thread's stages; pipelined, the localizer's own (its clock) are reported as
        # work beside the loop (``trace``), since they overlap the odometry of the next frames
        self.clock = StageClock() if pipelined else localizer.clock
        self.frames = frames
        self.timestamps, self.online = np.zeros(frames), np.full((frames, 4, 4), np.nan)
        self.claimed, self.sigma, self.odo_ok = np.zeros(frames, bool), np.full(frames, np.inf), np.ones(frames, bool)
        self.state: list[tuple[str, int]] = []  # (state, backend session) per frame
        self.records: list[PlaceMatchRecord] = []
        self.k = 0  # frames done (through the localizer)
        self._submitted = 0  # frames through the odometry
        self._t0 = time.perf_counter()
        self._pool = ThreadPoolExecutor(1, "slam-recognizer") if parallel and not localizer.uses_positions else None
        self._loc_pool = ThreadPoolExecutor(1, "slam-localizer") if pipelined else None
        self._history: list[np.ndarray] = []  # the last window_frames descriptors (the recognizer's window)
        self._failed = False  # a frame's localizer step raised: the frames after it are not stepped
        self.overlapped = StageClock()  # the recognizer's own time in its thread
        self.stopped: dict | None = None  # {frame, error}: set by the caller when a step failed
        localizer.score_rows = frames * len(localizer.track.map_poses) <= SCORE_ROWS_MAX
        self.rows: list = []  # each frame's PlaceMatch.scores (None: the recognizer gave none)

    def _query(self, k: int, window: np.ndarray) -> PlaceMatch | None:
        with self.overlapped("recognizer"):
            return self.loc.query_ahead(k, window)

    def close(self) -> None:
        for pool in (self._pool, self._loc_pool):
            if pool is not None:
                pool.shutdown(wait=True)

    def step(self, frame) -> FrameOutcome:
        """The next frame, through to its outcome."""
        out = self.submit(frame).result()
        if out is None:
            raise RuntimeError(f"the session loop stopped at frame {self.k}: no frame after it is localized")
        return out

    def submit(self, frame) -> Future:
        """The next frame's odometry here, its localization (pipelined) in the localizer thread:
        a future of its ``FrameOutcome`` (None for a frame after one whose step raised)."""
        k = self._submitted
        with self.clock("descriptor"):
            d = self.descriptor.compute(self.place_image(frame))
        self._history = [*self._history, np.asarray(d, np.float32)][-self.loc.window_frames:]
        # no position input: the recognizer runs beside the odometry (both release the GIL)
        job = self._pool.submit(self._query, k, np.stack(self._history)) if self._pool is not None else None
        with self.clock("odometry"):
            odo = self.odo.step(frame)
        self.odo_ok[k] = k == 0 or odo.ok
        self._submitted = k + 1
        if self._loc_pool is not None:
            return self._loc_pool.submit(self._localize, k, frame, odo, d, job)
        done: Future = Future()
        try:
            done.set_result(self._localize(k, frame, odo, d, job))
        except BaseException as exc:  # noqa: BLE001 - raised by the caller's result(), as a plain call would
            done.set_exception(exc)
        return done

    def _localize(self, k: int, frame, odo, d: np.ndarray, job) -> FrameOutcome | None:
        if self._failed:
            return None
        try:
            with self.overlapped("localizer") if self._loc_pool is not None else nullcontext():
                with self.loc.clock("recognizer (waiting, run beside the odometry)"):
                    ahead = None if job is None else job.result()
                self.timestamps[k] = float(frame.timestamp)
                out = self.loc.step(k, self.timestamps[k], None if k == 0 else odo, d, frame, ahead)
        except BaseException:
            self._failed = True
            raise
        if out.record is not None:
            self.records.append(out.record)
        if out.state is State.tracking and out.pose is not None:
            self.online[k], self.claimed[k] = out.pose, out.claimed
        self.sigma[k], self.k = out.sigma_m, k + 1
        self.state.append((out.state.value, out.session))
        self.rows.append(None if out.match is None else out.match.scores)
        return out

    def trace(self) -> LoopTrace:
        """The products of the frames done (a frame the loop stopped in is not one of them)."""
        n, loc, st = self.k, self.loc, self.loc.stats
        pos = np.stack(loc.positions[:n]) if loc.positions else None
        try:  # an ill-posed graph (the loop stopped) has no smoothed estimate: the online one stands in
            fused = loc.final_poses()[:n]
        except BackendError:
            fused = self.online[:n].copy()
        return LoopTrace(self.timestamps[:n], self.online[:n], self.claimed[:n], np.stack(loc.local[:n]),
                         [r for r in self.records if r.query_idx < n], self.sigma[:n], self.state[:n],
                         time.perf_counter() - self._t0, self.odo_ok[:n], fused, np.stack(loc.desc[:n]), pos, vars(st),
                         self.clock.to_json(), stopped=self.stopped, score_rows=stacked_rows(self.rows[:n]),
                         overlapped_seconds=self.overlapped_seconds())

    def overlapped_seconds(self) -> dict:
        """The threads' own time (``timing.StageClock.to_json``): the recognizer, and pipelined the
        localizer in all and its parts (``localizer: verification`` ...)."""
        out = self.overlapped.to_json()
        if self._loc_pool is not None:
            out.update({f"localizer: {k}": v for k, v in self.loc.clock.to_json().items()})
        return out
