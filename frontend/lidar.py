"""KISS-ICP odometry (PRBonn kiss-icp 1.3.0) on LiDAR clouds or on clouds back-projected from depth.

Input: ``points`` (N, 3) in the sensor frame when given, else a cloud from ``images['depth']``
(float32 metres) and rig.left.K, subsampled every ``depth_stride`` pixels; the cloud is then in
the camera frame, so the poses are of the left camera as for the visual sources.

Presets: ``profile="indoor"`` (depth cameras: max_range 6 m, voxel 0.08 m, initial threshold
0.3 m, min motion 0.01 m) and ``"outdoor"`` (LiDAR: kiss-icp's defaults, max_range 100 m,
voxel = max_range / 100). Default: indoor for depth clouds, outdoor for ``points``.

Information (KISS-ICP reports no covariance): the point-to-plane Gauss-Newton Hessian of the
registered scan,  sum_i J_i^T J_i / point_sigma^2  with  J_i = [(p_i x n_i)^T, n_i^T]  (normals by
PCA of 8 neighbours), scaled by ``information_scale`` (neighbouring residuals are correlated), and
capped by the calibrated per-step sigmas ``rot_sigma_deg`` / ``trans_sigma_m`` (0.3 deg / 1 cm
indoor, 0.1 deg / 5 cm outdoor) so no step claims more than the method delivers. Directions the
geometry does not constrain (a corridor of flat walls over flat ground) get ~zero information,
and the message says "degenerate". A step fails
(ok=False) when the cloud has fewer than ``min_points`` points after range filtering, or when the
ICP correction w.r.t. the constant-velocity prediction exceeds ``max_correction_m`` (a jump ICP
cannot be trusted with); the source then resets its map and starts over on the next cloud.
"""

from __future__ import annotations

import logging
from typing import Any, Mapping

import numpy as np

from frontend.base import OdometryStep, StereoRig, information_from_sigmas

log = logging.getLogger(__name__)

PROFILES: dict[str, dict[str, float]] = {
    "indoor": dict(max_range=6.0, min_range=0.2, voxel_size=0.08, initial_threshold=0.3, min_motion_th=0.01,
                   rot_sigma_deg=0.3, trans_sigma_m=0.01, max_correction_m=0.3),
    "outdoor": dict(max_range=100.0, min_range=0.5, voxel_size=1.0, initial_threshold=2.0, min_motion_th=0.1,
                    rot_sigma_deg=0.1, trans_sigma_m=0.05, max_correction_m=3.0),
}


def depth_to_cloud(depth: np.ndarray, K: np.ndarray, stride: int = 4, max_depth: float = np.inf) -> np.ndarray:
    """(H, W) float32 metres (0 invalid) -> (M, 3) camera-frame points, every ``stride`` pixels."""
    d = np.asarray(depth, np.float64)[::stride, ::stride]
    v, u = np.mgrid[0 : depth.shape[0] : stride, 0 : depth.shape[1] : stride]
    ok = np.isfinite(d) & (d > 0) & (d < max_depth)
    z = d[ok]
    x = (u[ok] - K[0, 2]) / K[0, 0] * z
    y = (v[ok] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


class KissIcpOdometry:
    """Params: profile (indoor | outdoor | None: by input), max_range, min_range, voxel_size,
    max_points_per_voxel (20), initial_threshold, min_motion_th, deskew (False), depth_stride (4),
    min_points (200), rot_sigma_deg, trans_sigma_m, max_correction_m, point_sigma_m (None: voxel
    size), information_scale (5.0, calibrated on 7-Scenes: mean chi2 ~6); None takes the profile's."""

    name = "kiss-icp"

    def __init__(self, rig: StereoRig | None = None, profile: str | None = None, max_range: float | None = None,
                 min_range: float | None = None, voxel_size: float | None = None, max_points_per_voxel: int = 20,
                 initial_threshold: float | None = None, min_motion_th: float | None = None, deskew: bool = False,
                 depth_stride: int = 4, min_points: int = 200, rot_sigma_deg: float | None = None,
                 trans_sigma_m: float | None = None, max_correction_m: float | None = None,
                 point_sigma_m: float | None = None, information_scale: float = 5.0) -> None:
        if profile is not None and profile not in PROFILES:
            raise ValueError(f"kiss-icp: unknown profile {profile!r}; use {', '.join(PROFILES)}")
        if deskew:
            # Deskewing needs each point's time within the sweep; the sources give (N, 3) clouds
            # only, and KISS-ICP normalises all-equal times to 0/0 = NaN and aborts the process.
            raise ValueError("kiss-icp: deskew needs per-point timestamps, which this source does not receive "
                             "(clouds are (N, 3)); leave deskew off")
        self.rig = rig
        self.profile = profile
        self.overrides = {k: v for k, v in dict(max_range=max_range, min_range=min_range, voxel_size=voxel_size,
                                                 initial_threshold=initial_threshold, min_motion_th=min_motion_th,
                                                 rot_sigma_deg=rot_sigma_deg, trans_sigma_m=trans_sigma_m,
                                                 max_correction_m=max_correction_m).items() if v is not None}
        self.max_points_per_voxel = max_points_per_voxel
        self.deskew = deskew
        self.depth_stride = depth_stride
        self.min_points = min_points
        self.point_sigma_m = point_sigma_m  # None: the voxel size
        self.information_scale = information_scale
        self.reset()

    def reset(self) -> None:
        self._icp = None
        self._cfg: dict[str, float] | None = None
        self._velocity = np.eye(4)
        self._started = False

    def _settings(self, from_depth: bool) -> dict[str, float]:
        prof = self.profile or ("indoor" if from_depth else "outdoor")
        return {**PROFILES[prof], **self.overrides}

    def _new_icp(self, s: dict[str, float]):
        from kiss_icp.config import KISSConfig
        from kiss_icp.config.config import AdaptiveThresholdConfig, DataConfig, MappingConfig
        from kiss_icp.kiss_icp import KissICP

        cfg = KISSConfig(data=DataConfig(max_range=s["max_range"], min_range=s["min_range"], deskew=self.deskew),
                         mapping=MappingConfig(voxel_size=s["voxel_size"], max_points_per_voxel=self.max_points_per_voxel),
                         adaptive_threshold=AdaptiveThresholdConfig(initial_threshold=s["initial_threshold"],
                                                                    min_motion_th=s["min_motion_th"]))
        return KissICP(cfg)

    def _cloud(self, images: Mapping[str, np.ndarray], points: np.ndarray | None) -> tuple[np.ndarray, bool]:
        if points is not None:
            return np.asarray(points, np.float64).reshape(-1, 3), False
        if "depth" in images:
            if self.rig is None:
                raise ValueError("kiss-icp on depth images needs the rig's camera intrinsics (rig.left.K)")
            return depth_to_cloud(images["depth"], self.rig.left.K, self.depth_stride), True
        raise ValueError(f"kiss-icp needs a point cloud or a 'depth' image, got images {sorted(images)} and no points")

    def step(self, timestamp: float, images: Mapping[str, np.ndarray], points: np.ndarray | None = None) -> OdometryStep:
        cloud, from_depth = self._cloud(images, points)
        s = self._cfg or self._settings(from_depth)
        r = np.linalg.norm(cloud, axis=1) if len(cloud) else np.zeros(0)
        n_valid = int(np.sum(np.isfinite(r) & (r > s["min_range"]) & (r < s["max_range"])))
        if n_valid < self.min_points:
            self._icp = None
            return OdometryStep.failed(self._velocity.copy(), f"only {n_valid} points in range")
        cloud = cloud[np.isfinite(r)]
        if self._icp is None:
            self._cfg = s
            self._icp = self._new_icp(s)
            self._icp.register_frame(cloud, np.zeros(len(cloud)))
            first = not self._started
            self._started = True
            if first:
                return OdometryStep(np.eye(4), np.zeros((6, 6)), True, n_valid, True, "initialised")
            return OdometryStep.failed(self._velocity.copy(), "re-initialised after a loss")
        prev = self._icp.last_pose.copy()
        predicted = prev @ self._icp.last_delta
        _, self._last_source = self._icp.register_frame(cloud, np.zeros(len(cloud)))
        T_prev_curr = np.linalg.inv(prev) @ self._icp.last_pose
        correction = np.linalg.norm((np.linalg.inv(predicted) @ self._icp.last_pose)[:3, 3])
        if correction > s["max_correction_m"]:
            self._icp = None  # the map may now hold the bad scan: start over
            return OdometryStep.failed(self._velocity.copy(), f"ICP jumped {correction:.2f} m from the prediction")
        self._velocity = T_prev_curr
        info, degenerate = self._information(self._last_source, s)
        return OdometryStep(T_prev_curr, info, True, n_valid, False, "degenerate geometry" if degenerate else "")

    def _information(self, pts: np.ndarray, s: dict[str, float]) -> tuple[np.ndarray, bool]:
        """(6, 6) point-to-plane information of the step from the (M, 3) registered scan points."""
        from scipy.spatial import cKDTree

        cap = information_from_sigmas(np.radians(s["rot_sigma_deg"]), s["trans_sigma_m"])
        if len(pts) < 20:
            return np.zeros((6, 6)), True
        _, nn = cKDTree(pts).query(pts, k=8)
        nb = pts[nn] - pts[nn].mean(axis=1, keepdims=True)
        _, _, Vt = np.linalg.svd(nb, full_matrices=False)
        n = Vt[:, 2, :]  # smallest principal direction = normal, (M, 3)
        J = np.concatenate([np.cross(pts, n), n], axis=1)
        H = J.T @ J / (self.point_sigma_m or s["voxel_size"]) ** 2 * self.information_scale
        # Cap at the calibrated information (Loewner order): whiten by it, clip eigenvalues at 1.
        c = np.sqrt(np.diag(cap))
        w, V = np.linalg.eigh(H / np.outer(c, c))
        w = np.clip(w, 0.0, 1.0)
        degenerate = bool(w.min() < 1e-2)
        return ((V * w) @ V.T) * np.outer(c, c), degenerate
