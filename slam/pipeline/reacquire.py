"""How place matches become constraints in the localization session: ``MatchPolicy``.

LOST: every match is a candidate; the session relocalizes when ``relocalization.consistency_window``
recent candidates agree with one rigid motion of the odometry, when ``consistency_window_verified``
of them agree with the anchor a geometrically verified match implies, or when
``geometric_relocalization`` verified matches in a row imply one anchor (geometry alone).
TRACKING: a match is gated against the prediction, verified every ``verification.every``-th time
(and whenever an unverified match would add nothing), and added as a robust constraint; a frame
without an accepted match is verified against the map place nearest to its estimate.
The policy owns its evidence (candidates, contradictions, verified anchors, the last appearance
constraint) and counts, acts only through ``Track.anchor`` / ``Track.add_constraint``, and
returns a ``Decision`` per match.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass

import numpy as np

from frontend.base import information_from_sigmas
from loop_closure.base import PlaceMatch
from slam.errors import ConfigError
from slam.geometry import rotation_angle
from slam.pipeline.relocalize import consistent_anchor, geometric_anchor
from slam.pipeline.settings import SessionParams
from slam.pipeline.trace import Decision, PolicyStats
from slam.pipeline.track import State, Track

log = logging.getLogger(__name__)

VERIFIED_REFINES_FIT_DEG = 20.0  # a verified anchor replaces an agreeing fit's (within gate_m and this)
CANDIDATE_POOL = 4  # ranked places asked of the recognizer per verify_candidates (room for the skipped neighbours)


@dataclass
class _Candidate:
    k: int  # query frame
    ref: int  # matched place
    score: float


class MatchPolicy:
    """The match -> constraint decisions of one localization run (all its backend sessions).

    track: the session state (``track.Track``); verifier: ``verify.Verifier`` or None;
    ref_frame(r): the reference Frame r (images for verification); clock: ``timing.StageClock``.
    """

    def __init__(self, s: SessionParams, track: Track, min_score: float, verifier=None, ref_frame=None,
                 clock=None, map_covariances: np.ndarray | None = None) -> None:
        from slam.pipeline.timing import StageClock

        if s.tracking.appearance_constraint not in ("pose", "position", "none", "auto"):
            raise ConfigError(f"session.tracking.appearance_constraint must be auto, pose, position or none, "
                              f"got {s.tracking.appearance_constraint!r}")
        self.s, self.track, self.min_score = s, track, min_score
        self.verifier, self.ref_frame = verifier, ref_frame
        # (N, 6, 6) map poses' marginal covariances, added to a verified constraint's (None: not)
        self.map_covariances = None if map_covariances is None else np.asarray(map_covariances, np.float64)
        self.clock = clock if clock is not None else StageClock()
        r = s.relocalization
        self.cands, self.contra = (deque(maxlen=max(1, 2 * r.consistency_window)) for _ in range(2))  # _Candidate
        # (k, T_map_chain) implied by the recent verified matches while lost
        self.vanchors: deque = deque(maxlen=max(1, 2 * r.consistency_window_verified, r.geometric_relocalization))
        self.rejections = 0  # self-consistent contradicting matches in a row (loss evidence)
        self.last_appearance: int | None = None  # frame of the last appearance-only constraint (and its place)
        self.last_appearance_ref, self.map_travel = 0, False
        self.rotation: tuple[int, int, np.ndarray] | None = None  # (frame, place, R_query_ref) of a rotation-only verification
        self._map_tree, self._since_map_try, self.stats = None, 0, PolicyStats()

    def reset(self) -> None:  # a new backend session (after a loss): the evidence of the old one is void
        for buf in (self.cands, self.contra, self.vanchors):
            buf.clear()
        self.rejections = 0

    # ------------------------------------------------------------------ entry points
    def on_match(self, k: int, m: PlaceMatch, frame) -> Decision:
        if m.score < self.min_score:
            return Decision(reason="low score")
        if self.track.state is State.lost:
            return self._try_relocalize(k, m, frame)
        return self._track_match(k, m, frame)

    def on_unmatched(self, k: int, frame) -> Decision | None:
        """Tracking, no accepted match at frame k: a verified, plausible pose on the map place
        nearest to the prediction (every ``track_map_every`` frames) is a constraint."""
        every = self.s.tracking.track_map_every
        if self.track.state is not State.tracking or every <= 0:
            return None
        self._since_map_try += 1
        if self._since_map_try < every:
            return None
        t = self.track
        if self._map_tree is None:
            from scipy.spatial import cKDTree

            self._map_tree = cKDTree(t.map_poses[:, list(t.axes), 3])
        d, r = self._map_tree.query(t.predicted(k)[list(t.axes), 3])
        if d > self.s.tracking.gate_m:
            return None
        self._since_map_try = 0
        T = self._verify(frame, int(r))
        if T is None or not self._add_constraint(k, int(r), T, 0.0):
            return None
        self.stats.map_tracked += 1
        self.contra.clear()
        self.rejections = 0
        return Decision(True, True, f"verified on map place {int(r)} (nearest to the estimate)")

    # ------------------------------------------------------------------ lost
    def _consistent(self, cands, window: int | None = None):
        """``relocalize.consistent_anchor`` over the recent candidates of this session. Agreeing
        matches must span at least the fit tolerance (a standing vehicle's matches to one place
        agree with any anchor), in the data's scale (consistency_m)."""
        r, t = self.s.relocalization, self.track
        W = r.consistency_window if window is None else window
        pool = [c for c in cands if t.in_session(c.k)]
        if len(pool) < W:
            return None
        local = np.stack([t.local[c.k] for c in pool])
        return consistent_anchor(local, t.map_poses[[c.ref for c in pool]], t.axes, W, r.consistency_m, r.consistency_m)

    def _support(self, T_map_chain: np.ndarray, cands) -> list[_Candidate]:
        """The candidates of this session whose place the anchor explains (planar residual at most
        2 x consistency_m)."""
        t = self.track
        a, b = t.axes
        out = []
        for c in cands:
            if not t.in_session(c.k):
                continue
            p = T_map_chain[:3, :3] @ t.local[c.k][:3, 3] + T_map_chain[:3, 3]
            if np.hypot(*(p[[a, b]] - t.map_poses[c.ref, [a, b], 3])) <= 2.0 * self.s.relocalization.consistency_m:
                out.append(c)
        return out

    def _verified_alternative(self, frame, m: PlaceMatch) -> tuple[PlaceMatch, np.ndarray] | None:
        """Lost, and the top-1 place did not verify: the next-best places the recognizer ranked,
        each at least consistency_m from those tried (not the same view again), up to
        ``relocalization.verify_candidates`` places in all; the first that verifies, as a match
        with its pose. ORB-SLAM3 likewise checks several candidate keyframes."""
        r = self.s.relocalization
        P = self.track.map_poses[:, :3, 3]
        tried = [m.ref_idx]
        for ref in m.alternatives:
            if len(tried) >= r.verify_candidates:
                break
            if min(np.linalg.norm(P[ref] - P[j]) for j in tried) < r.consistency_m:
                continue
            tried.append(ref)
            if (T := self._verify(frame, ref)) is not None:
                self.stats.verified_alternatives += 1
                return PlaceMatch(m.query_idx, ref, m.score), T
        return None

    def _verified_anchor(self) -> tuple[np.ndarray, int] | None:
        """(T_map_chain, support) of the best recent verified match whose anchor at least
        ``consistency_window_verified`` recent matches agree with. Two independent cues: appearance
        sequences alone can be confidently and consistently wrong for a dozen frames."""
        r = self.s.relocalization
        Wv = r.consistency_window_verified
        recent = list(self.cands)[-2 * Wv:]
        best = None
        for _, T in self.vanchors:
            sup = self._support(T, recent)
            span = np.ptp(np.stack([self.track.local[c.k][:3, 3] for c in sup]), axis=0) if sup else np.zeros(3)
            if len(sup) >= Wv and np.linalg.norm(span) >= r.consistency_m and (best is None or len(sup) > best[1]):
                best = (T, len(sup))
        return best

    def _try_relocalize(self, k: int, m: PlaceMatch, frame) -> Decision:
        t, r = self.track, self.s.relocalization
        self.cands.append(_Candidate(k, m.ref_idx, m.score))
        fit = self._consistent(self.cands)
        Wv, G = r.consistency_window_verified, r.geometric_relocalization
        geometry = fit is not None or Wv > 0 or G > 0  # a verified pose can decide something
        verified = self._verify(frame, m.ref_idx) if geometry else None
        if verified is None and geometry and (alt := self._verified_alternative(frame, m)):
            m, verified = alt
            self.cands[-1] = _Candidate(k, m.ref_idx, m.score)
        T_v = None
        if verified is not None:
            T_v = t.map_poses[m.ref_idx] @ np.linalg.inv(verified) @ np.linalg.inv(t.local[k])
            self.vanchors.append((k, T_v))
        T_anchor = how = None
        refusal = None  # (offset, gate, T, how) of the first anchor the dead-reckoned estimate refused
        for T, why in self._anchor_proposals(k, fit, T_v):
            if (off := self._dead_reckoning_offset(k, T)) is None:
                T_anchor, how = T, why
                break
            refusal = refusal or (*off, T, why)
        if T_anchor is None and refusal is not None:
            if not self._refused(k, *refusal[:2]):
                return Decision(reason=f"lost: anchor {refusal[0]:.0f} m from the dead-reckoned estimate "
                                       f"(gate {refusal[1]:.0f} m)")
            T_anchor, how = refusal[2:]  # the estimate was dropped: the best anchor stands
        if T_anchor is None:
            return Decision(reason="lost: waiting for consistent matches")
        t.anchor(T_anchor)
        self.stats.relocalizations += 1
        self.stats.events.append(f"frame {k}: relocalized (session {t.session}, {how})")
        log.info("frame %d: relocalized in session %d (%s)", k, t.session, how)
        for c in self._support(T_anchor, list(self.cands)[:-1]):
            self._add_constraint(c.k, c.ref, None, c.score)  # only the matches the anchor explains
        if refusal is None or self._support(T_anchor, [self.cands[-1]]):  # not a match of a refused run
            self._add_constraint(k, m.ref_idx, verified, m.score)
        self.cands.clear()
        self.vanchors.clear()
        return Decision(True, verified is not None, "relocalized", how)

    def _anchor_proposals(self, k: int, fit, T_v: np.ndarray | None):
        """The anchors the evidence implies, best first (lazily: the first one accepted ends it):
        the consistent fit (refined by an agreeing verified pose), ``geometric_relocalization``
        verified matches, a verified match with its agreeing matches; while a dead-reckoned estimate
        refuses them, the fit of the candidates a refused fit does not explain."""
        r = self.s.relocalization
        if fit is not None:
            T_anchor = fit.T_map_session
            if T_v is not None:
                D = np.linalg.inv(T_anchor) @ T_v
                if np.linalg.norm(D[:3, 3]) < self.s.tracking.gate_m and np.degrees(rotation_angle(D)) < VERIFIED_REFINES_FIT_DEG:
                    T_anchor = T_v  # the verified pose is finer than the fit of place positions
            yield T_anchor, f"{fit.n} consistent matches, fit rms {fit.rms_m:.2f} m"
        G = r.geometric_relocalization
        if (T_geo := geometric_anchor(list(self.vanchors), k, G, r.consistency_m, r.geometric_agreement_deg)) is not None:
            yield T_geo, f"{G} verified matches with agreeing anchors"
        if r.consistency_window_verified > 0 and (best := self._verified_anchor()) is not None:
            yield best[0], f"a verified match and {best[1]} agreeing matches"
        if fit is not None and self.track.dead_reckoned is not None:
            explained = {c.k for c in self._support(fit.T_map_session, self.cands)}
            rest = self._consistent([c for c in self.cands if c.k not in explained])
            if rest is not None:
                yield rest.T_map_session, f"{rest.n} consistent matches beside a refused run, fit rms {rest.rms_m:.2f} m"

    def _dead_reckoning_offset(self, k: int, T_anchor: np.ndarray) -> tuple[float, float] | None:
        """Lost after an unsure estimate: (offset, gate) when the anchor puts frame k farther from
        the dead-reckoned estimate than the gate max(gate_m, gate_sigmas x its sigma) (the tracking
        gate, with the odometry's grown uncertainty); None when it is within (or there is none)."""
        t, tr = self.track, self.s.tracking
        dr = t.dead_reckoned
        if dr is None:
            return None
        if dr.k != k:  # it is stepped with every frame's odometry: never expected; said, not hidden
            t.dead_reckoned = None
            msg = f"frame {k}: the dead-reckoned estimate dropped (it was at frame {dr.k})"
            self.stats.events.append(msg)
            log.warning(msg)
            return None
        d, gate = dr.offset_m(T_anchor @ t.local[k], t.local[k]), max(tr.gate_m, tr.gate_sigmas * dr.sigma_m)
        return None if d <= gate else (d, gate)

    def _refused(self, k: int, d: float, gate: float) -> bool:
        """Every anchor of frame k was refused: counted; after ``loss.after_rejections`` refused
        frames the estimate is dropped (as tracking is lost after as many contradicting matches):
        True, the best anchor then stands; False while the estimate holds."""
        t = self.track
        dr = t.dead_reckoned
        dr.refusals += 1
        self.stats.refused_by_dead_reckoning += 1
        n = self.s.loss.after_rejections
        if n is not None and dr.refusals >= n:
            t.dead_reckoned = None
            self.stats.events.append(f"frame {k}: the dead-reckoned estimate dropped ({dr.refusals} anchors refused)")
            return True
        if dr.refusals == 1:
            self.stats.events.append(f"frame {k}: relocalization refused ({d:.0f} m from the dead-reckoned "
                                     f"estimate, gate {gate:.0f} m)")
        return False

    # ------------------------------------------------------------------ tracking
    def _track_match(self, k: int, m: PlaceMatch, frame) -> Decision:
        tr, pred = self.s.tracking, self.track.predicted(k)
        d = float(np.linalg.norm(pred[:3, 3] - self.track.map_poses[m.ref_idx, :3, 3]))
        if d > self._gate_m():
            return self._contradicted(k, m, f"gated: {d:.1f} m from the estimate")
        # verify on the cadence, and whenever an unverified match would add nothing (none: always)
        every = 1 if tr.appearance_constraint == "none" else max(1, self.s.verification.every)
        share = self.s.verification.every_above_claim_share
        unsure = share > 0 and tr.claim_sigma_m is not None and self.track.last_sigma > share * tr.claim_sigma_m
        due = self.stats.accepted % every == 0 or unsure or self.skip_appearance(k, m.ref_idx)
        verified = self._verify(frame, m.ref_idx) if due else None
        if verified is not None and not self._agrees(pred, m.ref_idx, verified):
            verified = None  # a verified pose the estimate cannot be at: the geometry is wrong, not the place
        if not self._add_constraint(k, m.ref_idx, verified, m.score):
            return self._contradicted(k, m, "rejected by the chi2 gate")
        self.contra.clear()
        self.rejections = 0
        return Decision(True, verified is not None, "verified" if verified is not None else "gated in")

    def _contradicted(self, k: int, m: PlaceMatch, reason: str) -> Decision:
        """A match the estimate rejects: evidence that the estimate may be wrong (loss evidence)."""
        self.stats.rejected += 1
        self.contra.append(_Candidate(k, m.ref_idx, m.score))
        if self._consistent(self.contra) is not None:
            self.rejections += 1
        return Decision(reason=reason)

    # ------------------------------------------------------------------ geometry and constraints
    def _verify(self, frame, r: int) -> np.ndarray | None:
        """T_query_ref (body frame) from geometric verification, or None."""
        if self.verifier is None or self.ref_frame is None or frame is None:
            return None
        with self.clock("reference frame read"):
            ref = self.ref_frame(r)
        with self.clock("verification"):
            res = self.verifier.verify(frame, ref)
        # plausible for the same place seen again: within the offset gate, turned at most as far as
        # the reference turns over that travel (verification.max_angle_deg, from the data)
        v = self.s.verification
        R = getattr(res, "R_query_ref", None)  # essential matrix (mono): a rotation, no pose
        if R is not None and np.degrees(rotation_angle(R)) <= v.max_angle_deg:
            self.rotation = (frame.index, r, R)
        T = None if res is None else res.T_query_ref
        if T is None or np.linalg.norm(T[:3, 3]) > v.max_offset_m or np.degrees(rotation_angle(T)) > v.max_angle_deg:
            return None
        return T

    def _gate_m(self) -> float:
        """How far from the prediction a match may be: gate_m, widened with the estimate's sigma."""
        tr = self.s.tracking
        return max(tr.gate_m, tr.gate_sigmas * self.track.last_sigma)

    def _agrees(self, pred: np.ndarray, r: int, T_q_r: np.ndarray) -> bool:
        """Is the pose a verified recognizer match implies within gate_sigmas of the prediction
        ``pred`` (the place gate in position; the verified and predicted heading sigmas combined in
        rotation)? A wrong place can verify; a map place chosen by the prediction itself
        (on_unmatched) is not held to it: there the verification corrects a prediction gone wrong."""
        t, tr, v = self.track, self.s.tracking, self.s.verification
        T = np.linalg.inv(pred) @ t.map_poses[r] @ np.linalg.inv(T_q_r)
        gate_deg = tr.gate_sigmas * float(np.hypot(v.sigma_deg, t.last_sigma_deg))
        return bool(np.linalg.norm(T[:3, 3]) <= self._gate_m() and np.degrees(rotation_angle(T)) <= gate_deg)

    def _add_constraint(self, k: int, r: int, T_q_r: np.ndarray | None, score: float) -> bool:
        """Into the graph; False when the backend's chi2 gate rejects it."""
        tr, v = self.s.tracking, self.s.verification
        info = information_from_sigmas(np.radians(v.sigma_deg), v.sigma_m)
        if T_q_r is not None and self.map_covariances is not None:
            # the between factor's error lives in the map pose's body frame, where its marginal is
            info = np.linalg.inv(np.linalg.inv(info) + self.map_covariances[r])
        T, rot = T_q_r, (self.rotation[2] if self.rotation is not None and self.rotation[:2] == (k, r) else None)
        if T is None and rot is None and self.skip_appearance(k, r):
            return True  # an agreeing appearance match with no geometry: evidence for the state, not a factor
        if T is None and tr.appearance_constraint in ("pose", "auto"):
            self.last_appearance, self.last_appearance_ref, T = k, r, np.eye(4)  # at the place, facing its way (or turned as verified: mono)
            T[:3, :3] = np.eye(3) if rot is None else rot
            sig = tr.appearance_rot_sigma_deg if rot is None else v.sigma_deg  # place_position_sigma_m in position
            info = information_from_sigmas(np.radians(sig), self.track.backend.place_position_sigma_m)
        if not self.track.add_constraint(k, r, T, info, score):
            return False
        self.stats.accepted += 1
        self.stats.verified += int(T_q_r is not None)
        return True

    def skip_appearance(self, k: int, r: int) -> bool:
        """Does an unverified match of frame k to place r add no factor? Always with ``none``; with
        ``auto`` until the camera has moved appearance_spacing_m (the data's scale) since the last
        one (until then they share one error, the offset between the views: a car, every frame; a
        kitchen's handheld camera, ~35), by its chain, or, when its scale is borrowed (``map_travel``:
        mono), by the map: a scale gone wrong low must not silence the places that would correct it."""
        mode, last, t = self.s.tracking.appearance_constraint, self.last_appearance, self.track
        if mode != "auto" or last is None or last >= len(t.local) or not t.in_session(last):
            return mode == "none"
        on_map = np.linalg.norm(t.map_poses[r, :3, 3] - t.map_poses[self.last_appearance_ref, :3, 3]) if self.map_travel else 0.0
        return max(t.travelled(k, last), float(on_map)) < self.s.tracking.appearance_spacing_m
