"""RGB-D visual odometry: GFTT + KLT on the colour image, 3-D points from the depth image, PnP RANSAC.

Images: ``rgb`` (BGR or grey uint8) and ``depth`` (float32 metres, 0 = invalid) registered to the
colour camera (rig.left). Depth noise model (structured light / ToF, Khoshelham & Elberink 2012):
sigma_Z = depth_sigma_coeff * Z^2, which enters the PnP information (frontend.pnp).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from frontend.base import StereoRig
from frontend.features import to_grey
from frontend.stereo import split_params
from frontend.tracking import PnpTracker


class RgbdOdometry(PnpTracker):
    """RGB-D VO. Params: the tracker's (see frontend.stereo.StereoOdometry) plus min_depth_m (0.2),
    max_depth_m (None: every depth the sensor reports; the depth sigma weighs far points), depth_sigma_coeff (0.003 per metre), max_depth_jump (0.05: relative depth
    spread in the 3x3 neighbourhood above which a corner sits on an edge and is dropped)."""

    name = "rgbd"

    def __init__(self, rig: StereoRig | None = None, min_depth_m: float = 0.2, max_depth_m: float | None = None,
                 depth_sigma_coeff: float = 0.003, max_depth_jump: float = 0.05, **params: Any) -> None:
        if rig is None:
            raise ValueError("rgbd odometry needs a rig with the colour camera's intrinsics (rig.left.K)")
        # Calibrated on 7-Scenes ground truth (per-step chi2 of the errors vs GT: mean ~6 at 0.001):
        # the depth is not registered to the colour camera, so the PnP model is ~1000x optimistic.
        params.setdefault("information_scale", 0.001)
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
        super().__init__(rig.left.K, tp)

    def _prepare(self, images: Mapping[str, np.ndarray]) -> np.ndarray:
        colour = images.get("rgb", images.get("left"))
        if colour is None or "depth" not in images:
            raise ValueError(f"rgbd odometry needs 'rgb' and 'depth' images, got {sorted(images)}")
        d = np.asarray(images["depth"], np.float32)
        if d.ndim != 2:
            raise ValueError(f"depth: expected an (H, W) float32 image in metres, got shape {d.shape}")
        self._depth_img = np.nan_to_num(d, nan=0.0, posinf=0.0)
        return to_grey(colour, "rgb")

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
