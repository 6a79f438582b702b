"""The synthetic traversal as a Dataset: stereo + depth + LiDAR + GPS + ground truth, rendered
lazily per frame (nothing but the shared world and the poses is held in memory)."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from frontend.base import CameraModel, StereoRig
from slam.datasets.base import Dataset, Frame, GpsFix
from slam.datasets.synthetic import conditions as cond
from slam.datasets.synthetic.lidar import lidar_scan
from slam.datasets.synthetic.render import CameraRays, ViewBuffers, render_view
from slam.datasets.synthetic.traversal import CONDITIONS, GPS_SIGMA, condition_id, make_gps, make_path
from slam.datasets.synthetic.world import build_world
from slam.errors import DatasetError
from slam.geometry import Trajectory

log = logging.getLogger(__name__)

BASELINE = 0.5  # m
FOCAL_PER_WIDTH = 0.575  # fx = 0.575 * width: ~82 deg horizontal field of view
MAX_RANGE = 200.0  # m; depth is 0 beyond (and for the sky)
ORIGIN_LATLON = (51.7520, -1.2577)  # where the town's ENU origin sits on Earth (for GpsFix.latlon)
EARTH_R = 6378137.0


def make_rig(width: int, height: int) -> StereoRig:
    """Rectified stereo: pixel centres at integer coordinates, principal point at the centre."""
    f = FOCAL_PER_WIDTH * width
    cam = CameraModel.from_params(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)
    T_lr = np.eye(4)
    T_lr[0, 3] = BASELINE
    return StereoRig(left=cam, right=cam, T_left_right=T_lr, T_body_left=np.eye(4), depth_scale=1.0, rectified=True)


class SyntheticDataset(Dataset):
    """One traversal of the synthetic town.

    images: ``left``, ``right`` (H, W) uint8 grey, rectified; ``depth`` (H, W) float32 metres along
    the left camera's z axis, 0 where nothing is hit within 200 m (sky). points: (N, 3) LiDAR
    cloud in the left camera frame (the LiDAR is co-located with the left camera, 360 deg x 32
    beams, 80 m). gps: a fix of the left camera's position every 4th frame (1 Hz; ENU metres in the
    world frame, ~2 m white noise plus a slow ~1.5 m bias; sigma reported), else None. gt_pose:
    T_world_leftcam (body = left camera; world = the town's ENU frame, z up). Frames are 4 Hz.
    The cameras are level (no roll or pitch): the column ray caster relies on it.
    """

    def __init__(self, condition: str = "day", seed: int = 0, width: int = 512, height: int = 384,
                 frames: int | None = None, length: float | None = None, lidar: bool = True,
                 name: str | None = None) -> None:
        if condition not in CONDITIONS:
            raise DatasetError(f"synthetic: unknown condition {condition!r}; use one of {', '.join(CONDITIONS)}")
        if width < 32 or height < 24:
            raise DatasetError(f"synthetic: image size {width}x{height} too small (at least 32x24)")
        if frames is not None and frames < 1:
            raise DatasetError(f"synthetic: frames must be >= 1, got {frames}")
        if length is not None and length <= 0:
            raise DatasetError(f"synthetic: length must be > 0 metres, got {length}")
        self.condition = condition
        self.seed = int(seed)
        self.width, self.height = int(width), int(height)
        self.lidar = bool(lidar)
        self.name = name or f"synthetic-{condition}"
        self.world = build_world(self.seed)
        self.path = make_path(self.world, condition, length=length, frames=frames)
        self.gps = make_gps(self.world, condition, self.path)
        self._gps_at = {int(i): k for k, i in enumerate(self.gps.frame)}
        self.rig = make_rig(self.width, self.height)
        self.gt = Trajectory(self.path.timestamps, self.path.poses, np.arange(len(self.path.timestamps)))
        self._pano = cond.sky_panorama(self.seed, condition)
        self._rays = CameraRays.from_K(self.rig.left.K, self.width, self.height)

    def __len__(self) -> int:
        return len(self.path.timestamps)

    def __getstate__(self) -> dict:
        # The world (~55 MB) is rebuilt from the seed (cached per process) instead of pickled.
        state = dict(self.__dict__)
        state.pop("world")
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.world = build_world(self.seed)

    @property
    def timestamps(self) -> np.ndarray:
        return self.path.timestamps

    @property
    def sensors(self) -> tuple[str, ...]:
        return ("left", "right", "depth")

    def _check(self, index: int) -> int:
        i = int(index)
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(f"{self.name}: frame {index} out of range 0..{len(self) - 1}")
        return i

    def camera_pose(self, index: int, camera: str = "left") -> np.ndarray:
        """T_world_cam (4, 4) of the left or right camera at a frame."""
        T = self.path.poses[self._check(index)]
        return T @ self.rig.T_left_right if camera == "right" else T.copy()

    def view(self, index: int, camera: str = "left") -> tuple[ViewBuffers, cond.ViewInfo]:
        """Geometry buffers (albedo, depth, kind, world points ...) of one camera at a frame."""
        i = self._check(index)
        T = self.camera_pose(i, camera)
        yaw = float(self.path.yaw[i])
        vb = render_view(self.world, T[:3, 3], yaw, self._rays, MAX_RANGE)
        return vb, cond.ViewInfo(T[:3, 3].copy(), yaw, self._rays.dirs(yaw)[0], self._rays.slopes)

    def image(self, index: int, camera: str = "left", condition: str | None = None) -> np.ndarray:
        """(H, W) uint8 image of one camera (optionally under another condition, same path)."""
        vb, info = self.view(index, camera)
        return self._appearance(vb, info, index, camera, condition or self.condition)

    def _appearance(self, vb, info, index, camera, condition) -> np.ndarray:
        pano = self._pano if condition == self.condition else cond.sky_panorama(self.seed, condition)
        rng = np.random.default_rng([self.seed, 30, condition_id(condition), int(index), camera == "right"])
        return cond.apply_condition(condition, vb, info, self.rig.left.K, self.world, pano, rng)

    def __getitem__(self, index: int) -> Frame:
        return self.read(index)

    def read(self, index: int, sensors: tuple[str, ...] | None = None) -> Frame:
        """Only the views ``sensors`` asks for are rendered (``depth`` is the left view's;
        ``points`` the LiDAR scan, when the dataset has one); None: all of them."""
        i = self._check(index)
        want = set(self.sensors) | {"points"} if sensors is None else set(sensors)
        images: dict[str, np.ndarray] = {}
        for cam in ("left", "right"):
            if cam not in want and not (cam == "left" and "depth" in want):
                continue
            vb, info = self.view(i, cam)
            if cam in want:
                images[cam] = self._appearance(vb, info, i, cam, self.condition)
            if cam == "left" and "depth" in want:
                images["depth"] = vb.depth
        T = self.path.poses[i]
        points = None
        if self.lidar and "points" in want:
            rng = np.random.default_rng([self.seed, 40, condition_id(self.condition), i])
            points = lidar_scan(self.world, T, rng=rng)
        return Frame(i, float(self.path.timestamps[i]), images, points, self._fix(i), T.copy())

    def _fix(self, i: int) -> GpsFix | None:
        k = self._gps_at.get(i)
        if k is None:
            return None
        p = self.gps.position[k]
        lat = ORIGIN_LATLON[0] + np.degrees(p[1] / EARTH_R)
        lon = ORIGIN_LATLON[1] + np.degrees(p[0] / (EARTH_R * np.cos(np.radians(ORIGIN_LATLON[0]))))
        return GpsFix(float(self.path.timestamps[i]), p.copy(), GPS_SIGMA.copy(), (float(lat), float(lon)))

    def gps_track(self) -> list[GpsFix]:
        return [f for f in (self._fix(int(i)) for i in self.gps.frame) if f is not None]


def _int(options: dict[str, Any], key: str) -> int | None:
    v = options.pop(key, None)
    return None if v is None else int(v)


def open_synthetic(path: Any = None, **options: Any) -> SyntheticDataset:
    """Loader for the registry: ``synthetic:night`` passes variant="night"; options: condition,
    seed, width, height, frames, length (m), lidar."""
    if path is not None:
        raise DatasetError(f"synthetic: the generated dataset takes no path (got {path}); use synthetic:CONDITION")
    opts = dict(options)
    variant = opts.pop("variant", None)
    condition = str(opts.pop("condition", variant or "day"))
    if variant and variant != condition:
        raise DatasetError(f"synthetic: variant {variant!r} conflicts with condition {condition!r}")
    seed, width, height, frames = _int(opts, "seed"), _int(opts, "width"), _int(opts, "height"), _int(opts, "frames")
    length = opts.pop("length", None)
    lidar = opts.pop("lidar", True)
    name = opts.pop("name", None)
    if opts:
        raise DatasetError(f"synthetic: unknown options {sorted(opts)}; known: condition, seed, width, height, "
                           "frames, length, lidar")
    if isinstance(lidar, str):
        lidar = lidar.lower() not in ("0", "false", "no", "off")
    # 0 is a size (too small, said by the constructor), not "the default" (it rendered 512 x 384)
    return SyntheticDataset(condition, 0 if seed is None else seed, 512 if width is None else width,
                            384 if height is None else height, frames,
                            None if length is None else float(length), bool(lidar), name)
