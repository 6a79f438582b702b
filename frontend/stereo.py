"""Stereo visual odometry: GFTT + KLT tracking, row-constrained stereo matching, PnP RANSAC.

Metric scale comes from the baseline. Depth of a corner is  Z = fx * b / d  with disparity d from
KLT along the rectified row; its uncertainty  sigma_Z = Z^2 sigma_d / (fx b)  (``disparity_sigma_px``)
enters the pose information (see frontend.pnp). Unrectified (distorted) rigs, e.g. EuRoC, are
rectified first with cv2.stereoRectify; poses are reported in the original left-camera frame.
"""

from __future__ import annotations

import logging
from dataclasses import fields
from typing import Any, Mapping

import numpy as np

from frontend.base import OdometryStep, StereoRig
from frontend.features import FeatureParams, stereo_disparity, to_grey
from frontend.geometry_utils import inverse_pose, transform_information
from frontend.tracking import PnpTracker, TrackingParams

log = logging.getLogger(__name__)


def split_params(params: dict[str, Any]) -> tuple[TrackingParams, dict[str, Any]]:
    """Keyword parameters -> TrackingParams (incl. FeatureParams fields) and the remaining ones."""
    feat_names = {f.name for f in fields(FeatureParams)}
    track_names = {f.name for f in fields(TrackingParams)} - {"features"}
    feat = {k: params.pop(k) for k in list(params) if k in feat_names}
    track = {k: params.pop(k) for k in list(params) if k in track_names}
    return TrackingParams(features=FeatureParams(**feat), **track), params


class Rectifier:
    """Undistort + rectify a stereo pair (cv2.stereoRectify); R1 rotates original-left to rectified-left."""

    def __init__(self, rig: StereoRig) -> None:
        import cv2

        assert rig.right is not None
        L, R = rig.left, rig.right
        T_right_left = inverse_pose(rig.T_left_right)
        size = (L.width, L.height)
        R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(L.K, np.asarray(L.dist, np.float64), R.K, np.asarray(R.dist, np.float64), size,
                                                    T_right_left[:3, :3], T_right_left[:3, 3], flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
        self.maps_l = cv2.initUndistortRectifyMap(L.K, L.dist, R1, P1, size, cv2.CV_16SC2)
        self.maps_r = cv2.initUndistortRectifyMap(R.K, R.dist, R2, P2, size, cv2.CV_16SC2)
        self.K = P1[:3, :3].copy()
        self.baseline = float(abs(P2[0, 3] / P2[0, 0]))
        self.T_rect_orig = np.eye(4)
        self.T_rect_orig[:3, :3] = R1

    def __call__(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        return (cv2.remap(left, *self.maps_l, cv2.INTER_LINEAR), cv2.remap(right, *self.maps_r, cv2.INTER_LINEAR))


class StereoOdometry(PnpTracker):
    """Stereo VO. Images ``left`` and ``right`` (grey uint8; RGB converted).

    Params (keywords): the TrackingParams / FeatureParams fields (max_corners, quality,
    min_distance, klt_window, klt_levels, fb_threshold_px, fb_check, reproj_px, ransac_iterations,
    min_inliers, min_init_points, kf_min_inliers, kf_min_ratio, kf_max_translation,
    information_scale, min_sigma_px, max_guess_frames, blank_min_mean, blank_min_std) and
    disparity_sigma_px (0.5), min_disparity_px (1.0), max_dy_px (1.5), max_depth_m (None: 150 b).
    """

    name = "stereo"

    def __init__(self, rig: StereoRig | None = None, disparity_sigma_px: float = 0.5, min_disparity_px: float = 1.0,
                 max_dy_px: float = 1.5, max_depth_m: float | None = None, **params: Any) -> None:
        if rig is None or rig.right is None:
            raise ValueError("stereo odometry needs a StereoRig with a right camera (the dataset gives none)")
        tp, rest = split_params(dict(params))
        if rest:
            raise TypeError(f"stereo odometry: unknown parameters {sorted(rest)}")
        self.rig = rig
        self.rectifier = None if rig.rectified and not rig.left.distorted else Rectifier(rig)
        K = rig.left.K if self.rectifier is None else self.rectifier.K
        self.baseline = rig.baseline if self.rectifier is None else self.rectifier.baseline
        if self.baseline <= 0:
            raise ValueError("stereo odometry: the rig's baseline is zero (T_left_right has no translation)")
        self.disparity_sigma_px = disparity_sigma_px
        self.min_disparity_px = min_disparity_px
        self.max_dy_px = max_dy_px
        self.max_depth_m = max_depth_m if max_depth_m is not None else 150.0 * self.baseline
        self._right: np.ndarray | None = None
        self._left: np.ndarray | None = None
        super().__init__(K, tp)

    def _prepare(self, images: Mapping[str, np.ndarray]) -> np.ndarray:
        if "left" not in images or "right" not in images:
            raise ValueError(f"stereo odometry needs 'left' and 'right' images, got {sorted(images)}")
        left, right = to_grey(images["left"], "left"), to_grey(images["right"], "right")
        if self.rectifier is not None:
            left, right = self.rectifier(left, right)
        self._left, self._right = left, right
        return left

    def _depth(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        assert self._left is not None and self._right is not None
        fb = self.K[0, 0] * self.baseline
        d, ok = stereo_disparity(self._left, self._right, pts, self.p.features, self.max_dy_px, self.min_disparity_px,
                                 fb / 0.1)
        z = fb / np.maximum(d, 1e-6)
        ok &= z < self.max_depth_m
        xyz = np.stack([(pts[:, 0] - self.K[0, 2]) / self.K[0, 0] * z, (pts[:, 1] - self.K[1, 2]) / self.K[1, 1] * z, z], 1)
        sigma = z**2 * self.disparity_sigma_px / fb
        return xyz, sigma, ok

    def step(self, timestamp: float, images: Mapping[str, np.ndarray], points: np.ndarray | None = None) -> OdometryStep:
        s = super().step(timestamp, images, points)
        if self.rectifier is None:
            return s
        # Back from the rectified to the original left-camera frame.
        A = self.rectifier.T_rect_orig
        T = inverse_pose(A) @ s.T_prev_curr @ A
        info = transform_information(s.information, inverse_pose(A)) if s.ok else s.information
        return OdometryStep(T, info, s.ok, s.inliers, s.keyframe, s.message)
