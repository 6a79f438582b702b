"""Keyframe-based feature tracking with PnP: the shared engine of the stereo and RGB-D sources.

Per frame: KLT-track the corners from the previous image; PnP RANSAC of their keyframe 3-D points
against the tracked pixels (seeded with a constant-velocity guess); LM refinement on inliers;
outliers are dropped from the tracks. A new keyframe is made when too few inliers remain: its
corners are re-detected and get fresh 3-D points from the subclass's depth (stereo or depth image).

Failure policy: a dark/blank frame, too few tracks or a PnP with too few inliers gives, unless
the subclass measures the step another way (``_rescue``: the RGB-D source aligns its depth images),
``OdometryStep.failed`` with a constant-velocity guess (identity after ``max_guess_frames``) and
zero information; the next usable frame re-initialises a keyframe (that step is not-ok too, since
its motion relative to the lost frame is unknown) and tracking resumes from there.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from frontend.base import OdometryStep
from frontend.features import FeatureParams, detect_corners, is_blank, track_klt
from frontend.geometry_utils import inverse_pose
from frontend.pnp import solve_pnp

log = logging.getLogger(__name__)


@dataclass
class TrackingParams:
    """Tuning of the PnP tracker. Names are the keyword parameters of the sources."""

    features: FeatureParams = field(default_factory=FeatureParams)
    reproj_px: float = 2.0  # RANSAC inlier threshold
    # A cap, not a count: OpenCV stops at the confidence (0.999) once the consensus is clear. It
    # only binds at low inlier shares, where 100 EPnP samples of 5 points miss a 1/3 consensus
    # two times in three (the town at night: 11 failed steps of 559 at 100, 6 at 2000).
    ransac_iterations: int = 2000
    min_inliers: int = 25  # below: tracking lost (no confident pose from fewer)
    # A PnP consensus of under this share of the tracks is a weak one: on the town at night those
    # steps (a third of the tracks or fewer) were 0.6-1.8 m off where the others were < 0.3 m.
    # Such a step is reported failed (the constant-velocity guess) and a keyframe starts at the
    # frame, so tracking goes on from it without a reset (see docs/odometry.md).
    min_inlier_ratio: float = 0.35
    min_init_points: int = 50  # 3-D points a keyframe needs
    kf_min_inliers: int = 300  # new keyframe when fewer inliers remain...
    kf_min_ratio: float = 0.6  # ... or fewer than this share of the keyframe's points
    kf_max_translation: float | None = None  # [m] new keyframe after this much motion (None: off)
    # Multiplies the PnP information: the independent-points model is ~100x optimistic in
    # information (10x in sigma) against KITTI ground truth (mean per-step chi2 ~8 for 6 dof at
    # 0.01; see frontend.pnp). Correlated errors (calibration, tracking) are what it misses.
    information_scale: float = 0.01
    min_sigma_px: float = 0.5
    max_guess_frames: int = 10  # constant-velocity guesses for at most this many failed frames
    blank_min_mean: float = 8.0
    blank_min_std: float = 4.0


@dataclass
class _Keyframe:
    points3d: np.ndarray  # (N, 3) in the keyframe camera frame
    depth_sigma: np.ndarray  # (N,) metres
    size: int  # points at creation


class PnpTracker:
    """Base class: subclasses provide ``_prepare(images) -> grey`` and ``_depth(pts) -> (xyz, sigma, ok)``."""

    name = "pnp"
    # Does ``_rescue`` measure anything? Only then is the motion model's spread collected (a
    # rotation vector per tracked step, on the hot path of every source otherwise).
    rescues = False

    def __init__(self, K: np.ndarray, params: TrackingParams) -> None:
        self.K = np.asarray(K, np.float64)
        self.p = params
        self.reset()

    # -- subclass hooks -----------------------------------------------------------------------
    def _prepare(self, images: Mapping[str, np.ndarray]) -> np.ndarray:
        raise NotImplementedError

    def _depth(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 2) pixels of the current frame -> (N, 3) points, (N,) depth sigma, (N,) ok."""
        raise NotImplementedError

    def _rescue(self, guess: np.ndarray) -> OdometryStep | None:
        """An ok step measured another way when the sparse PnP failed on this frame (None: none).
        ``guess``: the constant-velocity T_prev_curr. The RGB-D source aligns the depth images."""
        return None

    # -- state --------------------------------------------------------------------------------
    def reset(self) -> None:
        self._kf: _Keyframe | None = None
        self._prev_grey: np.ndarray | None = None
        self._pts: np.ndarray = np.zeros((0, 2), np.float32)  # (N, 2) in the previous image
        self._T_kf_prev = np.eye(4)
        self._velocity = np.eye(4)
        self._failed_run = 0
        self._started = False
        # Changes of the velocity between consecutive tracked steps (twists), the motion model's
        # own spread on this data: what a rescued step is held to (``_rescued``).
        self._accel: deque[np.ndarray] = deque(maxlen=100)
        self._started_velocity = False

    def _guess(self) -> np.ndarray:
        return self._velocity.copy() if self._failed_run <= self.p.max_guess_frames else np.eye(4)

    def _fail(self, message: str) -> OdometryStep:
        self._failed_run += 1
        log.debug("%s: %s", self.name, message)
        return OdometryStep.failed(self._guess(), message)

    def _make_keyframe(self, grey: np.ndarray, tracked: np.ndarray) -> bool:
        """Keyframe at the current image from ``tracked`` corners plus new ones; False if too few."""
        new = detect_corners(grey, self.p.features, existing=tracked, max_new=self.p.features.max_corners - len(tracked))
        pts = np.concatenate([tracked.reshape(-1, 2), new]).astype(np.float32)
        xyz, sig, ok = self._depth(pts)
        if ok.sum() < self.p.min_init_points:
            self._kf = None
            return False
        self._kf = _Keyframe(xyz[ok], sig[ok], int(ok.sum()))
        self._pts = pts[ok]
        self._T_kf_prev = np.eye(4)
        return True

    # -- the step -----------------------------------------------------------------------------
    def step(self, timestamp: float, images: Mapping[str, np.ndarray], points: np.ndarray | None = None) -> OdometryStep:
        grey = self._prepare(images)
        if is_blank(grey, self.p.blank_min_mean, self.p.blank_min_std):
            self._kf = None
            self._prev_grey = None
            return self._fail("dark or blank frame")
        if self._kf is None or self._prev_grey is None:
            first = not self._started
            if not self._make_keyframe(grey, np.zeros((0, 2), np.float32)):
                self._prev_grey = None
                message = "too few features with depth to initialise"
                return self._rescued(message) or self._fail(message)  # first frame: no model, no rescue
            self._prev_grey = grey
            self._started = True
            if first:
                self._failed_run = 0
                return OdometryStep(np.eye(4), np.zeros((6, 6)), True, int(len(self._pts)), True, "initialised")
            # Re-initialised after a loss: the motion since the lost frame is unknown.
            self._velocity = self._guess()
            message = "re-initialised after tracking loss"
            step = self._rescued(message) or self._fail(message)
            step.keyframe = True
            return step

        tracked, ok = track_klt(self._prev_grey, grey, self._pts, self.p.features)
        if ok.sum() < self.p.min_inliers:
            return self._lost(grey, f"only {int(ok.sum())} tracks survived KLT")
        guess = self._T_kf_prev @ self._velocity
        r = solve_pnp(self._kf.points3d[ok], tracked[ok], self.K, guess, self.p.reproj_px, self.p.ransac_iterations,
                      min_inliers=self.p.min_inliers, depth_sigma=self._kf.depth_sigma[ok], min_sigma_px=self.p.min_sigma_px)
        if not r.ok:
            return self._lost(grey, r.message)
        if len(r.inliers) < self.p.min_inlier_ratio * int(ok.sum()):
            return self._weak(grey, tracked[ok][r.inliers], f"weak PnP consensus: {len(r.inliers)} inliers of {int(ok.sum())}")
        T_prev_curr = inverse_pose(self._T_kf_prev) @ r.T_ref_curr
        # Keep only the inlier tracks.
        keep = np.flatnonzero(ok)[r.inliers]
        self._kf = _Keyframe(self._kf.points3d[keep], self._kf.depth_sigma[keep], self._kf.size)
        self._pts = tracked[keep]
        self._T_kf_prev = r.T_ref_curr
        if self.rescues and self._failed_run == 0 and self._started_velocity:
            self._accel.append(_twist(inverse_pose(self._velocity) @ T_prev_curr))
        self._started_velocity = True
        self._velocity = T_prev_curr
        self._failed_run = 0
        self._prev_grey = grey
        n = len(keep)
        make_kf = n < self.p.kf_min_inliers or n < self.p.kf_min_ratio * self._kf.size
        if self.p.kf_max_translation is not None:
            make_kf |= bool(np.linalg.norm(r.T_ref_curr[:3, 3]) > self.p.kf_max_translation)
        if make_kf and not self._make_keyframe(grey, self._pts):
            # This step is fine; without enough new depth the next one starts over.
            self._kf = None
        # The information is that of T_kf_curr; steps sharing a keyframe are correlated, which
        # this per-step information ignores (documented approximation).
        info = r.information * self.p.information_scale
        return OdometryStep(T_prev_curr, info, True, n, bool(make_kf), f"rms {r.rms_px:.2f} px")

    def _weak(self, grey: np.ndarray, inlier_pts: np.ndarray, message: str) -> OdometryStep:
        """A step not to be trusted: the guess goes out as a failed step, and a keyframe is made at
        this frame from the inlier tracks plus new corners, so the next step tracks from here."""
        step = self._restart(grey, inlier_pts, message)
        step.keyframe = self._kf is not None
        return step

    def _lost(self, grey: np.ndarray, message: str) -> OdometryStep:
        return self._restart(grey, np.zeros((0, 2), np.float32), f"tracking lost: {message}")

    def _restart(self, grey: np.ndarray, keep: np.ndarray, message: str) -> OdometryStep:
        """A failed step, and a new keyframe right here (from ``keep`` (K, 2) tracks plus new
        corners) so the next frame can track again."""
        if not self._make_keyframe(grey, keep):
            self._kf = None
        self._prev_grey = grey if self._kf is not None else None
        self._T_kf_prev = np.eye(4)
        return self._rescued(message) or self._fail(message)

    def _rescued(self, message: str) -> OdometryStep | None:
        """The subclass's other measurement of this step (``_rescue``), if any: an ok step, and the
        constant velocity goes on from it. The keyframe was made at this frame already."""
        # Held to the constant-velocity model: only right after a measured step (the guess is then
        # that step, not a guess of guesses), and within 3 sigma per axis of the velocity changes
        # seen between tracked steps. No model yet (fewer than 10 of them): no rescue.
        if self._failed_run > 0 or len(self._accel) < 10:
            return None
        guess = self._velocity
        step = self._rescue(guess)
        if step is None:
            return None
        sigma = np.sqrt(np.mean(np.square(self._accel), axis=0)) + 1e-9
        z = np.abs(_twist(inverse_pose(guess) @ step.T_prev_curr)) / sigma
        if z.max() > 3.0:
            log.debug("%s: rescue rejected, %.1f sigma from the constant-velocity guess", self.name, z.max())
            return None
        self._velocity = step.T_prev_curr
        self._failed_run = 0
        step.message = f"{step.message} (sparse: {message})"
        return step


def _twist(T: np.ndarray) -> np.ndarray:
    """(6,) rotation vector and translation of a small motion T (rot first, as the information)."""
    import cv2

    return np.concatenate([cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0].ravel(), T[:3, 3]])
