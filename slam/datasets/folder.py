"""A folder of images (``folder:DIR``): the loader for data that follows no published layout.

Layout: image files (png / jpg) in DIR (or DIR/images/), taken in sorted name order, plus optional
- ``times.txt``: one timestamp (s) per image; otherwise image k is at k / rate_hz;
- ``poses.txt``: ground truth T_world_cam, TUM (``t tx ty tz qx qy qz qw``, matched to the image
  times within max_diff) or KITTI (12 numbers, one row per image), told apart by the column count;
- ``gps.csv``: header ``timestamp,lat,lon[,alt]`` (WGS84 degrees; converted to local ENU metres
  around ``gps_origin``, default the first fix) or ``timestamp,x,y[,z]`` (metres, east/north/up);
  each fix is attached to the one image nearest in time (within half a frame period);
- ``intrinsics.txt``: ``fx fy cx cy`` (then the rig is that pinhole camera; without it rig is None).
Frames: ``rgb`` (H, W, 3) RGB uint8, or ``left`` (H, W) uint8 with ``grey=True``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from frontend.base import CameraModel, StereoRig
from slam.datasets.base import GpsFix
from slam.datasets.common import (
    FileDataset,
    FrameRecord,
    check_increasing,
    latlon_to_enu,
    list_images,
    parse_floats,
    read_csv,
    read_image,
    require_dir,
    text_lines,
)
from slam.datasets.registry import LoaderInfo, register_loader
from slam.errors import DatasetError, FileFormatError
from slam.geometry import associate
from slam.trajectory_io import read_kitti, read_tum

log = logging.getLogger(__name__)

LAYOUT = ("DIR/*.png|*.jpg (or DIR/images/), [times.txt], [poses.txt (TUM or KITTI)], "
          "[gps.csv: timestamp,lat,lon[,alt] or timestamp,x,y[,z]], [intrinsics.txt: fx fy cx cy]")
SUFFIXES = (".png", ".jpg", ".jpeg")


def _first_row_width(path: Path) -> int:
    for _n, line in text_lines(path):
        return len(line.replace(",", " ").split())
    raise FileFormatError(path, "at least one pose row (TUM: 8 numbers, KITTI: 12 numbers), the file is empty")


def read_poses(path: Path, t_images: np.ndarray, max_diff: float) -> list[np.ndarray | None]:
    """poses.txt in TUM or KITTI format -> one pose (or None) per image."""
    width = _first_row_width(path)
    if width == 12:
        traj = read_kitti(path)
        if len(traj) != len(t_images):
            raise FileFormatError(path, f"{len(t_images)} KITTI pose rows (one per image), found {len(traj)}")
        return list(traj.poses)
    if width == 8:
        traj = read_tum(path)
        pairs = associate(t_images, traj.timestamps, max_diff)
        out: list[np.ndarray | None] = [None] * len(t_images)
        for a, b in zip(pairs.a, pairs.b):
            out[a] = traj.poses[b]
        if len(pairs) < len(t_images):
            log.info("%s: %d of %d images have a pose within %.3f s", path, len(pairs), len(t_images), max_diff)
        return out
    raise FileFormatError(path, "TUM rows (8 numbers: t tx ty tz qx qy qz qw) or KITTI rows (12 numbers)",
                          got=f"{width} values in the first row")


def read_gps_csv(path: Path, sigma: float, origin: tuple[float, float, float] | None) -> list[GpsFix]:
    head = next(iter(text_lines(path, comment=None)), (1, ""))[1]
    cols = [c.strip().lower() for c in head.split(",")]
    if {"lat", "lon"} <= set(cols):
        table = read_csv(path, ["timestamp", "lat", "lon"], "timestamp,lat,lon[,alt]")
        t = table.floats(["timestamp"])[:, 0]
        ll = table.floats(["lat", "lon"])
        alt = table.floats(["alt"])[:, 0] if "alt" in table.columns else np.zeros(len(t))
        if len(t) == 0:
            return []
        o = origin if origin is not None else (float(ll[0, 0]), float(ll[0, 1]), float(alt[0]))
        enu = latlon_to_enu(ll[:, 0], ll[:, 1], alt, o)
        latlon = [(float(a), float(b)) for a, b in ll]
    elif {"x", "y"} <= set(cols):
        table = read_csv(path, ["timestamp", "x", "y"], "timestamp,x,y[,z]")
        t = table.floats(["timestamp"])[:, 0]
        xy = table.floats(["x", "y"])
        z = table.floats(["z"])[:, 0] if "z" in table.columns else np.zeros(len(t))
        enu = np.c_[xy, z]
        latlon = [None] * len(t)
    else:
        raise FileFormatError(path, "a header 'timestamp,lat,lon[,alt]' or 'timestamp,x,y[,z]'", 1, head)
    check_increasing(path, t, "timestamps", table.lines)
    s = np.full(3, float(sigma))
    return [GpsFix(float(t[i]), enu[i], s.copy(), latlon[i]) for i in range(len(t))]


class FolderDataset(FileDataset):
    """Sorted images with optional times, poses, GPS and intrinsics (see the module doc)."""

    def __init__(self, root: Path, name: str, condition: str, on_bad_frame: str, rate_hz: float, grey: bool,
                 gps_sigma: float, gps_origin, max_diff: float) -> None:
        require_dir(root, LAYOUT, "")
        img_dir = root
        images = list_images(root, SUFFIXES)
        if not images and (root / "images").is_dir():
            img_dir, images = root / "images", list_images(root / "images", SUFFIXES)
        if not images:
            raise DatasetError(f"{root}: no .png/.jpg images; expected layout: {LAYOUT}")
        times = root / "times.txt"
        if times.is_file():
            t = np.array([parse_floats(times, n, s, 1, "one timestamp in seconds")[0] for n, s in text_lines(times)])
            if len(t) != len(images):
                raise FileFormatError(times, f"{len(images)} timestamps (one per image in {img_dir}), found {len(t)}")
            check_increasing(times, t)
        else:
            if rate_hz <= 0:
                raise DatasetError(f"rate_hz must be > 0, got {rate_hz}")
            t = np.arange(len(images), dtype=np.float64) / rate_hz
        poses = read_poses(root / "poses.txt", t, max_diff) if (root / "poses.txt").is_file() else None
        self.grey = grey
        key = "left" if grey else "rgb"
        records = [FrameRecord(i, float(t[i]), {key: p}) for i, p in enumerate(images)]
        rig = None
        intr = root / "intrinsics.txt"
        if intr.is_file():
            rows = list(text_lines(intr))
            if len(rows) != 1:
                raise FileFormatError(intr, "one line 'fx fy cx cy'", got=f"{len(rows)} lines")
            fx, fy, cx, cy = parse_floats(intr, rows[0][0], rows[0][1], 4, "fx fy cx cy")
            h, w = read_image(images[0], "grey").shape[:2]
            rig = StereoRig(CameraModel.from_params(fx, fy, cx, cy, w, h), None)
        self._gps: list[GpsFix] = []
        gps_path = root / "gps.csv"
        if gps_path.is_file():
            self._gps = read_gps_csv(gps_path, gps_sigma, gps_origin)
        self.root = root
        super().__init__(name, condition, records, rig, on_bad_frame, poses)
        self._gps_by_number: dict[int, GpsFix] = {}
        if self._gps and len(self):
            period = float(np.median(np.diff(self.timestamps))) if len(self) > 1 else 1.0
            pairs = associate(np.array([g.timestamp for g in self._gps]), self.timestamps, 0.5 * period)
            self._gps_by_number = {self.record(int(b)).number: self._gps[a] for a, b in zip(pairs.a, pairs.b)}

    def _load_images(self, rec: FrameRecord) -> dict[str, np.ndarray]:
        return {k: read_image(p, "grey" if self.grey else "colour") for k, p in rec.files.items()}

    def _gps_of(self, rec: FrameRecord) -> GpsFix | None:
        return self._gps_by_number.get(rec.number)

    def gps_track(self) -> list[GpsFix]:
        return list(self._gps)

    @property
    def sensors(self) -> tuple[str, ...]:
        return ("left",) if self.grey else ("rgb",)


def open_folder(path: Path | str, name: str | None = None, condition: str = "", on_bad_frame: str = "raise",
                rate_hz: float = 1.0, grey: bool = False, gps_sigma: float = 5.0,
                gps_origin: tuple[float, float, float] | None = None, max_diff: float = 0.02) -> FolderDataset:
    """Open an image folder. rate_hz: frame rate when there is no times.txt; gps_sigma: metres per
    axis of every fix; gps_origin: (lat, lon, alt) of the local ENU frame (default: first fix)."""
    root = Path(path)
    return FolderDataset(root, name or root.name, condition, on_bad_frame, rate_hz, grey, gps_sigma, gps_origin,
                         max_diff)


register_loader(LoaderInfo("folder", open_folder, "a folder of images with optional times, poses, GPS, intrinsics",
                           LAYOUT, ""))
