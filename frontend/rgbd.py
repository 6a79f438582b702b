"""RGB-D visual odometry: GFTT + KLT on the colour image, 3-D points from the depth image, PnP RANSAC.

Images: ``rgb`` (RGB or grey uint8) and ``depth`` (float32 metres, 0 = invalid) registered to the
colour camera (rig.left). Depth noise model (structured light / ToF, Khoshelham & Elberink 2012):
sigma_Z = depth_sigma_coeff * Z^2, which enters the PnP information (frontend.pnp).

Dense fallback (``dense_fallback``, on by default): a step where the sparse PnP fails or is weak
(too few corners in the dark, snow flakes that are corners with the scene's depth behind them) is
measured by Open3D's dense RGB-D odometry instead (hybrid photometric + geometric term, Park et
al. 2017), seeded with the constant-velocity guess. The depth images carry the geometry even
where the colour image has no corners. It is accepted when at least ``min_inlier_ratio`` (the
PnP's own consensus share) of the current depth pixels, moved by it into the previous camera,
agree with the previous depth within 3 sigma_Z, and when it passes the tracker's motion-model gate
(frontend.tracking: right after a measured step, within 3 sigma of the velocity changes seen),
and reported as an ok step. Its information is
Open3D's correspondence information over sigma_Z^2 at the median depth, times
``dense_information_scale`` (4e-5: mean per-step chi2 of ~6 against 7-Scenes ground truth; the
town at night gave the same 4.1e-5, measured after the choice).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from frontend.base import OdometryStep, StereoRig
from frontend.features import to_grey
from frontend.geometry_utils import left_to_right_information
from frontend.stereo import split_params
from frontend.tracking import PnpTracker


class RgbdOdometry(PnpTracker):
    """RGB-D VO. Params: the tracker's (see frontend.stereo.StereoOdometry) plus min_depth_m (0.2),
    max_depth_m (None: every depth the sensor reports; the depth sigma weighs far points), depth_sigma_coeff (0.003 per metre), max_depth_jump (0.05: relative depth
    spread in the 3x3 neighbourhood above which a corner sits on an edge and is dropped),
    dense_fallback (True), dense_information_scale (4e-5); see the module docstring."""

    name = "rgbd"

    def __init__(self, rig: StereoRig | None = None, min_depth_m: float = 0.2, max_depth_m: float | None = None,
                 depth_sigma_coeff: float = 0.003, max_depth_jump: float = 0.05, dense_fallback: bool = True,
                 dense_information_scale: float = 4e-5, **params: Any) -> None:
        if rig is None:
            raise ValueError("rgbd odometry needs a rig with the colour camera's intrinsics (rig.left.K)")
        # Registered depth (rig.depth_registered, a fact of the dataset): the PnP tracker's own
        # scale, 0.01, calibrated on KITTI stereo (see frontend.tracking). Unregistered depth:
        # 0.001, calibrated on 7-Scenes ground truth (per-step chi2 of the errors: mean ~6), where
        # the depth camera is a few pixels off the colour one and the PnP model ~1000x optimistic.
        # On the town's registered depth the 0.001 was ~100x under-confident (mean chi2 0.05).
        params.setdefault("information_scale", 0.01 if rig.depth_registered else 0.001)
        tp, rest = split_params(dict(params))
        if rest:
            raise TypeError(f"rgbd odometry: unknown parameters {sorted(rest)}")
        self.rig = rig
        # No range cap by default: a 6 m cap (a Kinect's range) dropped every point of an outdoor
        # depth image beyond a car's bonnet and the town's RGB-D VO tracked 6 of 60 steps (50 without)
        self.min_depth_m = min_depth_m
        self.max_depth_m = np.inf if max_depth_m is None else float(max_depth_m)
        self.depth_sigma_coeff = depth_sigma_coeff
        self.max_depth_jump = max_depth_jump
        self._depth_img: np.ndarray | None = None
        self.dense_fallback = dense_fallback
        self.dense_information_scale = dense_information_scale
        super().__init__(rig.left.K, tp)

    @property
    def rescues(self) -> bool:  # type: ignore[override]
        return self.dense_fallback

    def reset(self) -> None:
        super().reset()
        self._frames: list[tuple[np.ndarray, np.ndarray]] = []  # the last two (grey, depth), oldest first

    def _prepare(self, images: Mapping[str, np.ndarray]) -> np.ndarray:
        colour = images.get("rgb", images.get("left"))
        if colour is None or "depth" not in images:
            raise ValueError(f"rgbd odometry needs 'rgb' and 'depth' images, got {sorted(images)}")
        d = np.asarray(images["depth"], np.float32)
        if d.ndim != 2:
            raise ValueError(f"depth: expected an (H, W) float32 image in metres, got shape {d.shape}")
        self._depth_img = np.nan_to_num(d, nan=0.0, posinf=0.0)
        grey = to_grey(colour, "rgb")
        self._frames = [*self._frames[-1:], (grey, self._depth_img)]
        return grey

    def _rescue(self, guess: np.ndarray) -> OdometryStep | None:
        """Dense RGB-D odometry from the previous frame to this one (see the module docstring)."""
        if not self.dense_fallback or len(self._frames) < 2:
            return None
        import open3d as o3d

        (g0, d0), (g1, d1) = self._frames
        if g0.shape != g1.shape or not (d0 > 0).any() or not (d1 > 0).any():
            return None
        valid = d1[(d1 > self.min_depth_m) & (d1 < self.max_depth_m)]
        if valid.size == 0:
            return None
        sigma_med = self.depth_sigma_coeff * float(np.median(valid)) ** 2
        h, w = d1.shape
        intr = o3d.camera.PinholeCameraIntrinsic(w, h, self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2])
        top = float(min(max(d0.max(), d1.max()), self.max_depth_m))
        opt = o3d.pipelines.odometry.OdometryOption()
        opt.depth_min, opt.depth_max, opt.depth_diff_max = float(self.min_depth_m), top, 3.0 * sigma_med

        def image(g: np.ndarray, d: np.ndarray):
            return o3d.geometry.RGBDImage.create_from_color_and_depth(
                o3d.geometry.Image(np.ascontiguousarray(g)), o3d.geometry.Image(np.ascontiguousarray(d, np.float32)),
                depth_scale=1.0, depth_trunc=top + 1.0, convert_rgb_to_intensity=True)

        ok, T, info = o3d.pipelines.odometry.compute_rgbd_odometry(
            image(g1, d1), image(g0, d0), intr, np.asarray(guess, np.float64),
            o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(), opt)
        if not ok:
            return None
        T = np.asarray(T, np.float64)
        agree, seen, valid_n = self._depth_agreement(T, d0, d1)
        if agree < self.p.min_inlier_ratio * valid_n:
            return None
        info6 = np.asarray(info, np.float64) / sigma_med**2 * self.dense_information_scale
        # Open3D's information is for a perturbation on the left, in the previous camera's frame
        # (exp(xi) T); every other source's (and GTSAM's) is on the right, in the current frame
        # (T exp(xi)): xi_left = Ad(T) xi_right, so I_right = Ad(T)^T I_left Ad(T).
        info6 = left_to_right_information(info6, T)
        return OdometryStep(T, info6, True, agree, False, f"dense RGB-D: {agree} of {seen} depth pixels agree")

    def _depth_agreement(self, T_prev_curr: np.ndarray, d0: np.ndarray, d1: np.ndarray,
                         stride: int = 4) -> tuple[int, int, int]:
        """Of the current frame's valid depth pixels (every ``stride``-th; their count is the third
        value), those landing on a valid depth of the previous image once moved by T_prev_curr
        (the second), and how many of those agree within 3 sigma_Z (the first)."""
        v, u = np.mgrid[0 : d1.shape[0] : stride, 0 : d1.shape[1] : stride]
        z = d1[v, u]
        m = (z > self.min_depth_m) & (z < self.max_depth_m)
        z, u, v = z[m], u[m], v[m]
        valid_n = len(z)
        K = self.K
        p = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1) @ T_prev_curr[:3, :3].T + T_prev_curr[:3, 3]
        front = p[:, 2] > self.min_depth_m
        p = p[front]
        uu = np.round(p[:, 0] / p[:, 2] * K[0, 0] + K[0, 2]).astype(int)
        vv = np.round(p[:, 1] / p[:, 2] * K[1, 1] + K[1, 2]).astype(int)
        inside = (uu >= 0) & (uu < d0.shape[1]) & (vv >= 0) & (vv < d0.shape[0])
        zp, z0 = p[inside, 2], d0[vv[inside], uu[inside]]
        has = z0 > 0
        zp, z0 = zp[has], z0[has]
        agree = np.abs(zp - z0) < 3.0 * self.depth_sigma_coeff * zp**2
        return int(agree.sum()), int(len(zp)), valid_n

    def _depth(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import cv2

        d = self._depth_img
        assert d is not None
        h, w = d.shape
        u = np.clip(np.round(pts[:, 0]).astype(int), 1, w - 2)
        v = np.clip(np.round(pts[:, 1]).astype(int), 1, h - 2)
        # 3x3 min / max: corners sit on depth edges often; a mixed neighbourhood is unreliable.
        k = np.ones((3, 3), np.uint8)
        dz = np.where(d > 0, d, np.float32(1e6))
        lo = cv2.erode(dz, k)[v, u]
        hi = cv2.dilate(d, k)[v, u]
        z = d[v, u].astype(np.float64)
        ok = (z > self.min_depth_m) & (z < self.max_depth_m) & (lo < 1e5) & ((hi - lo) < self.max_depth_jump * z)
        xyz = np.stack([(pts[:, 0] - self.K[0, 2]) / self.K[0, 0] * z, (pts[:, 1] - self.K[1, 2]) / self.K[1, 1] * z, z], 1)
        return xyz, self.depth_sigma_coeff * z**2, ok
