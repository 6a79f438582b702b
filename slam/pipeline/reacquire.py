"""How place matches become constraints in the localization session (``localization.Localizer``).

LOST: every match is a candidate; the session relocalizes when ``consistency_window`` recent
candidates agree with one rigid motion of the odometry (``relocalize.consistent_anchor``), or when
``consistency_window_verified`` of them agree with the anchor that a geometrically verified match
implies (two independent cues). TRACKING: a match is gated against the prediction, verified every
``verify_every``-th time, and added as a robust constraint; a frame without an accepted match is
verified against the map place nearest to its estimate (``track_map_every``).
Verified poses must be plausible for the same route driven again (``verify_max_offset_m`` /
``verify_max_angle_deg``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import Enum

import numpy as np

from backend.types import NodeKey, PlaceConstraint, RobustKernel
from loop_closure.base import PlaceMatch
from slam.geometry import rotation_angle
from slam.pipeline.outputs import PlaceMatchRecord
from slam.pipeline.relocalize import consistent_anchor

log = logging.getLogger(__name__)


class State(str, Enum):
    lost = "lost"
    tracking = "tracking"


@dataclass
class _Candidate:
    k: int
    ref: int
    score: float


class MatchHandling:
    """Mixin of ``Localizer``: the match -> constraint decisions (uses its graph, odometry chain,
    session state and stats)."""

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

    def _consistent(self, cands, window: int | None = None) -> object | None:
        """``relocalize.consistent_anchor`` over the recent candidates of this session."""
        W = self.s.consistency_window if window is None else window
        pool = [c for c in cands if self.session_of[c.k] == self.session]
        if len(pool) < W:
            return None
        local = np.stack([self.local[c.k] for c in pool])
        return consistent_anchor(local, self.map_poses[[c.ref for c in pool]], self.axes, W, self.s.consistency_m,
                                 self._min_span_m())

    def _min_span_m(self) -> float:
        """Agreeing matches must span at least the fit tolerance: a standing (or crawling) vehicle's
        matches to one place agree with any anchor (Nordland: 8 frames of the standing start
        matched one wrong place within 4 m). The tolerance is in the data's scale: a fixed 2 m
        floor held a kitchen's matches to a car's span and 7-Scenes never relocalized."""
        return self.s.consistency_m

    def _support(self, T_map_session: np.ndarray, cands) -> list[_Candidate]:
        """The candidates of this session whose place the anchor explains (planar residual at most
        2 x consistency_m)."""
        a, b = self.axes
        out = []
        for c in cands:
            if self.session_of[c.k] != self.session:
                continue
            p = T_map_session[:3, :3] @ self.local[c.k][:3, 3] + T_map_session[:3, 3]
            if np.hypot(*(p[[a, b]] - self.map_poses[c.ref, [a, b], 3])) <= 2.0 * self.s.consistency_m:
                out.append(c)
        return out

    def _verified_anchor(self) -> tuple[np.ndarray, int] | None:
        """(T_map_session, support) of the best recent verified match whose anchor at least
        ``consistency_window_verified`` of the recent matches agree with, or None. Two independent
        cues: a verified relative pose (geometry) and agreeing places (appearance + odometry);
        appearance sequences alone can be confidently and consistently wrong for a dozen frames."""
        Wv = self.s.consistency_window_verified
        recent = list(self.cands)[-2 * Wv:]
        best = None
        for _, T in self._vanchors:
            sup = self._support(T, recent)
            span = np.ptp(np.stack([self.local[c.k][:3, 3] for c in sup]), axis=0) if sup else np.zeros(3)
            if len(sup) >= Wv and np.linalg.norm(span) >= self._min_span_m() and (best is None or len(sup) > best[1]):
                best = (T, len(sup))
        return best

    def _geometric_anchor(self, k: int) -> np.ndarray | None:
        """T_map_session of the newest verified match when the last ``geometric_relocalization``
        verified matches (within twice as many frames) all imply the same anchor, else None."""
        G = self.s.geometric_relocalization
        recent = [(j, T) for j, T in self._vanchors if k - j < 2 * G]
        if G <= 0 or len(recent) < G:
            return None
        recent = recent[-G:]
        T_new = recent[-1][1]
        for _, T in recent[:-1]:
            D = np.linalg.inv(T_new) @ T
            if np.linalg.norm(D[:3, 3]) > self.s.consistency_m or np.degrees(rotation_angle(D)) > self.s.geometric_agreement_deg:
                return None
        return T_new

    def _try_relocalize(self, k: int, m: PlaceMatch, rec: PlaceMatchRecord) -> None:
        self.cands.append(_Candidate(k, m.ref_idx, m.score))
        fit = self._consistent(self.cands)
        Wv, G = self.s.consistency_window_verified, self.s.geometric_relocalization
        verified = self._verify(k, m.ref_idx) if fit is not None or Wv > 0 or G > 0 else None
        T_v = None
        if verified is not None:
            T_v = self.map_poses[m.ref_idx] @ np.linalg.inv(verified) @ np.linalg.inv(self.local[k])
            self._vanchors.append((k, T_v))
        if fit is not None:
            T_anchor, how = fit.T_map_session, f"{fit.n} consistent matches, fit rms {fit.rms_m:.2f} m"
            if T_v is not None:
                D = np.linalg.inv(T_anchor) @ T_v
                if np.linalg.norm(D[:3, 3]) < self.s.gate_m and np.degrees(rotation_angle(D)) < 20.0:
                    T_anchor = T_v  # the verified pose is finer than the fit of place positions
        elif (T_geo := self._geometric_anchor(k)) is not None:
            T_anchor, how = T_geo, f"{G} verified matches with agreeing anchors"
        else:
            best = self._verified_anchor() if Wv > 0 else None
            if best is None:
                rec.reason = "lost: waiting for consistent matches"
                return
            T_anchor, how = best[0], f"a verified match and {best[1]} agreeing matches"
        s = self.s
        # a weak prior on the anchor at the fit: position-only matches along a straight road leave
        # the roll about it unobservable; this keeps the system well posed without pinning it
        weak = np.diag([s.anchor_prior_rot_sigma_rad**-2] * 3 + [s.anchor_prior_trans_sigma_m**-2] * 3)
        # T_anchor maps the odometry chain (self.local) to the map; the graph's session frame is
        # the chain pose of the session's first frame
        self.graph.anchor_session(self.session, T_anchor @ self.session_origin, weak)
        self.state = State.tracking
        self.stats.relocalizations += 1
        self.stats.events.append(f"frame {k}: relocalized (session {self.session}, {how})")
        log.info("frame %d: relocalized in session %d (%s)", k, self.session, how)
        for c in self._support(T_anchor, list(self.cands)[:-1]):
            self._add_constraint(c.k, c.ref, None, c.score)  # only the matches the anchor explains
        self._add_constraint(k, m.ref_idx, verified, m.score)
        rec.accepted, rec.verified, rec.reason = True, verified is not None, "relocalized"
        self.cands.clear()
        self._vanchors.clear()
        self.dist_since_accept = 0.0

    def _track(self, k: int, m: PlaceMatch, rec: PlaceMatchRecord) -> None:
        pred = self.graph.pose(NodeKey(self.session, k))
        d = float(np.linalg.norm(pred[:3, 3] - self.map_poses[m.ref_idx, :3, 3]))
        gate = max(self.s.gate_m, self.s.gate_sigmas * self.last_sigma)
        if d > gate:
            self._contradicted(k, m, rec, f"gated: {d:.1f} m from the estimate")
            return
        # verify where it decides something: on the cadence, and (auto) whenever an unverified
        # match would add nothing; none: every match (geometry is all there is)
        every = 1 if self.s.appearance_constraint == "none" else max(1, self.s.verify_every)
        verified = self._verify(k, m.ref_idx) if self.stats.accepted % every == 0 or self._skip_appearance(k) else None
        if not self._add_constraint(k, m.ref_idx, verified, m.score):
            self._contradicted(k, m, rec, "rejected by the chi2 gate")
            return
        self.contra.clear()
        self.rejections = 0
        rec.accepted, rec.verified, rec.reason = True, verified is not None, "verified" if verified is not None else "gated in"
        self.dist_since_accept = 0.0

    def _contradicted(self, k: int, m: PlaceMatch, rec: PlaceMatchRecord, reason: str) -> None:
        """A tracking match the estimate rejects: counted, and kept as evidence that the estimate
        may be the wrong one (enough self-consistent rejections in a row lose the track)."""
        rec.reason = reason
        self.stats.rejected += 1
        self.contra.append(_Candidate(k, m.ref_idx, m.score))
        if self._consistent(self.contra) is not None:
            self.rejections += 1

    def _track_map(self, k: int, rec: PlaceMatchRecord | None) -> None:
        """Verify frame k against the map place nearest to its prediction; a verified, plausible
        relative pose goes in as a constraint (the recognizer's own match was gated or missing)."""
        self._since_map_try += 1
        if self._since_map_try < self.s.track_map_every:
            return
        if self._map_tree is None:
            from scipy.spatial import cKDTree

            self._map_tree = cKDTree(self.map_poses[:, list(self.axes), 3])
        pred = self.graph.pose(NodeKey(self.session, k))
        d, r = self._map_tree.query(pred[list(self.axes), 3])
        if d > self.s.gate_m:
            return
        self._since_map_try = 0
        T = self._verify(k, int(r))
        if T is None or not self._add_constraint(k, int(r), T, 0.0):
            return
        self.stats.map_tracked += 1
        self.contra.clear()
        self.rejections = 0
        self.dist_since_accept = 0.0
        if rec is not None:
            rec.reason += f"; verified on map place {int(r)} (nearest to the estimate)"

    def _verify(self, k: int, r: int) -> np.ndarray | None:
        """T_query_ref (body frame) from geometric verification, or None."""
        if self.verifier is None or self.ref_frame is None or self._query_frame is None:
            return None
        with self.clock("reference frame read"):
            ref = self.ref_frame(r)
        with self.clock("verification"):
            res = self.verifier.verify(self._query_frame, ref)
        if res is None or res.T_query_ref is None:
            return None
        # the same route driven again: the two views are a lane apart at most, facing the same way
        T = res.T_query_ref
        if np.linalg.norm(T[:3, 3]) > self.s.verify_max_offset_m or \
                np.degrees(rotation_angle(T)) > self.s.verify_max_angle_deg:
            return None
        return T

    def _add_constraint(self, k: int, r: int, T_q_r: np.ndarray | None, score: float) -> bool:
        """Into the graph; False when the backend's chi2 gate rejects it."""
        b, s = self.b, self.s
        info = self._verified_info()
        T = T_q_r
        if T is None and self._skip_appearance(k):
            # an agreeing appearance match with no geometry: evidence for the state, not a factor
            self.frames_since_accept = 0
            return True
        if T is None and s.appearance_constraint in ("pose", "auto"):
            self._last_appearance = k
            T = np.eye(4)  # at the place, facing its way; loose in rotation, place_position_sigma_m in position
            info = np.diag([np.radians(s.appearance_rot_sigma_deg) ** -2] * 3 + [b.place_position_sigma_m**-2] * 3)
        elif s.appearance_constraint not in ("pose", "position", "none", "auto"):
            from slam.errors import ConfigError

            raise ConfigError(f"session.appearance_constraint must be auto, pose, position or none, got {s.appearance_constraint!r}")
        c = PlaceConstraint(NodeKey(self.session, k), self._ensure_map_node(r), T, info,
                            b.place_position_sigma_m, RobustKernel(b.kernel), b.kernel_param, float(score))
        if self.graph.add_place_constraint(c):
            self.frames_since_accept = 0
            self.stats.accepted += 1
            self.stats.verified += int(T_q_r is not None)
            return True
        return False

    def _skip_appearance(self, k: int) -> bool:
        """Does an unverified match at frame k add no factor? Always with ``none``; with ``auto``
        until the camera has moved appearance_spacing_m (the data's scale) since the last
        appearance constraint: until then the matches share one error (the offset between the
        views). Every frame for a car at 2.7 m / frame and for Nordland's 240 m frames, every ~35
        for a handheld camera in a kitchen."""
        mode = self.s.appearance_constraint
        if mode != "auto":
            return mode == "none"
        last = self._last_appearance
        if last is None or last >= len(self.local) or self.session_of[last] != self.session:
            return False
        return float(np.linalg.norm(self.local[k][:3, 3] - self.local[last][:3, 3])) < self.s.appearance_spacing_m

    def _verified_info(self) -> np.ndarray:
        s = self.s
        return np.diag([np.radians(s.verified_sigma_deg) ** -2] * 3 + [s.verified_sigma_m**-2] * 3)
