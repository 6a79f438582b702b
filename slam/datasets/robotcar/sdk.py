"""Oxford RobotCar SDK files: camera models, extrinsics, Bayer demosaicing and the csv logs.

Conventions of the SDK (ori-mrg/robotcar-dataset-sdk), kept here:
- ``models/<camera>.txt``: ``fx fy cx cy``, then the 4x4 G_camera_image (image frame: x right,
  y down, z forward -> camera/vehicle frame: x forward, y right, z down).
  ``models/<camera>_distortion_lut.bin``: float64 [2, H*W]: for each undistorted pixel (row-major)
  the (x, y) pixel of the raw image to sample; optional (not in the public git repository).
- ``extrinsics/<sensor>.txt``: ``x y z roll pitch yaw``, the sensor's pose in the stereo frame,
  R = Rz(yaw) Ry(pitch) Rx(roll).
- stereo images are raw Bayer GBRG; ``stereo.timestamps``: ``<timestamp_us> <chunk>`` per line.
- ``gps/ins.csv`` and ``vo/vo.csv`` poses are built from ``x y z roll pitch yaw`` the same way.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.datasets.common import BadFrameError, parse_floats, read_csv, text_lines, check_increasing
from slam.errors import DatasetError, FileFormatError
from slam.geometry import Trajectory, from_euler_zyx

log = logging.getLogger(__name__)

URL = "https://robotcar-dataset.robots.ox.ac.uk"
SDK_URL = "https://github.com/ori-mrg/robotcar-dataset-sdk"
# Published csv headers of the dataset.
INS_COLUMNS = ("timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
               "velocity_north,velocity_east,velocity_down,roll,pitch,yaw").split(",")
GPS_COLUMNS = ("timestamp,num_satellites,latitude,longitude,altitude,latitude_sigma,longitude_sigma,"
               "altitude_sigma,northing,easting,down,utm_zone").split(",")
VO_COLUMNS = "source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw".split(",")
# The SDK's stereo Bumblebee images are GBRG. OpenCV names Bayer codes from the second row's second
# and third pixels, so GBRG (row 0: G B, row 1: R G) is COLOR_BayerGR2BGR; a test checks the colours.
_BAYER_GBRG_TO_BGR = "COLOR_BayerGR2BGR"
# Which model file the SDK uses for each stereo image folder (camera_model.py).
STEREO_MODELS = {"left": "stereo_wide_left", "right": "stereo_wide_right", "centre": "stereo_narrow_left"}


def xyzrpy_pose(v: np.ndarray) -> np.ndarray:
    """(4, 4) from x y z roll pitch yaw, R = Rz(yaw) Ry(pitch) Rx(roll) (the SDK's build_se3_transform)."""
    return from_euler_zyx(float(v[3]), float(v[4]), float(v[5]), np.asarray(v[:3], dtype=np.float64))


def xyzrpy_poses(v: np.ndarray) -> np.ndarray:
    """(N, 4, 4) from (N, 6) rows x y z roll pitch yaw: xyzrpy_pose for every row, in one call
    (INS logs have ~10^5 rows)."""
    from scipy.spatial.transform import Rotation

    v = np.asarray(v, dtype=np.float64).reshape(-1, 6)
    T = np.tile(np.eye(4), (len(v), 1, 1))
    if len(v):
        T[:, :3, :3] = Rotation.from_euler("ZYX", v[:, [5, 4, 3]]).as_matrix()
        T[:, :3, 3] = v[:, :3]
    return T


def demosaic_gbrg(raw: np.ndarray, path: Path) -> np.ndarray:
    """(H, W) uint8 GBRG mosaic -> (H, W, 3) BGR uint8."""
    import cv2

    if raw.ndim != 2:
        raise BadFrameError(path, f"expected a single-channel raw Bayer image, got shape {raw.shape}")
    return cv2.cvtColor(raw, getattr(cv2, _BAYER_GBRG_TO_BGR))


@dataclass(frozen=True)
class RobotCarCameraModel:
    """fx fy cx cy, G_camera_image (4, 4), and the undistortion maps (float32 (H, W) x, y) or None."""

    name: str
    fx: float
    fy: float
    cx: float
    cy: float
    G_camera_image: np.ndarray
    lut: tuple[np.ndarray, np.ndarray] | None = None


def find_sdk_root(traversal: Path, sdk_root: Path | str | None) -> Path:
    """``sdk_root``, else ``<traversal>/../robotcar-sdk``, else ``$SLAM_DATA/robotcar-sdk``; the
    first that holds models/. A DatasetError lists where it looked."""
    cands = [Path(sdk_root)] if sdk_root is not None else [traversal.parent / "robotcar-sdk"]
    if sdk_root is None and os.environ.get("SLAM_DATA"):
        cands.append(Path(os.environ["SLAM_DATA"]) / "robotcar-sdk")
    for c in cands:
        if (c / "models").is_dir():
            return c
    raise DatasetError(f"RobotCar SDK camera models not found (looked in {', '.join(str(c / 'models') for c in cands)}); "
                       f"give sdk_root=<folder with models/ and extrinsics/> (from {SDK_URL})")


def read_camera_model(models: Path, name: str, image_size: tuple[int, int] | None, use_lut: bool) -> RobotCarCameraModel:
    path = models / f"{name}.txt"
    if not path.is_file():
        raise DatasetError(f"missing RobotCar camera model {path}; expected `fx fy cx cy` then the 4x4 "
                           f"G_camera_image, as in {SDK_URL} models/")
    lines = list(text_lines(path))
    if len(lines) != 5:
        raise FileFormatError(path, "5 lines: `fx fy cx cy`, then 4 rows of G_camera_image", got=f"{len(lines)} lines")
    fx, fy, cx, cy = parse_floats(path, lines[0][0], lines[0][1], 4, "fx fy cx cy")
    G = np.stack([parse_floats(path, n, s, 4, "a row of the 4x4 G_camera_image") for n, s in lines[1:]])
    lut = None
    lut_path = models / f"{name}_distortion_lut.bin"
    if use_lut and lut_path.is_file():
        raw = np.fromfile(lut_path, dtype=np.float64)
        if image_size is None or raw.size != 2 * image_size[0] * image_size[1]:
            raise FileFormatError(lut_path, f"2 x {image_size} float64 (x, y) per undistorted pixel",
                                  got=f"{raw.size} values")
        w, h = image_size
        xy = raw.reshape(2, -1)
        lut = (xy[0].reshape(h, w).astype(np.float32), xy[1].reshape(h, w).astype(np.float32))
    return RobotCarCameraModel(name, fx, fy, cx, cy, G, lut)


def read_extrinsics(extrinsics: Path, sensor: str) -> np.ndarray:
    """T_stereo_sensor (4, 4) from extrinsics/<sensor>.txt."""
    path = extrinsics / f"{sensor}.txt"
    if not path.is_file():
        raise DatasetError(f"missing RobotCar extrinsics {path}; expected `x y z roll pitch yaw`, as in {SDK_URL} "
                           "extrinsics/")
    lines = list(text_lines(path))
    if not lines:
        raise FileFormatError(path, "one line `x y z roll pitch yaw`, the file is empty")
    n, s = lines[0]
    return xyzrpy_pose(parse_floats(path, n, s, 6, "x y z roll pitch yaw"))


def read_stereo_timestamps(path: Path) -> tuple[np.ndarray, list[int]]:
    """(N,) int64 microseconds and the 1-based lines of ``<timestamp_us> <chunk>`` rows."""
    stamps, lines = [], []
    for n, line in text_lines(path):
        parts = line.split()
        if len(parts) != 2 or not parts[0].isdigit() or not parts[1].isdigit():
            raise FileFormatError(path, "`<timestamp_us> <chunk>` (two integers) per line", n, line)
        stamps.append(int(parts[0]))
        lines.append(n)
    if not stamps:
        raise FileFormatError(path, "at least one `<timestamp_us> <chunk>` line, the file has none")
    t = np.array(stamps, dtype=np.int64)
    check_increasing(path, t, "image timestamps (us)", lines)
    return t, lines


@dataclass(frozen=True)
class InsLog:
    """INS poses T_ned_ins (N, 4, 4) at timestamps_us (N,) (only rows with status INS_SOLUTION_GOOD)."""

    timestamps_us: np.ndarray
    poses: np.ndarray


def read_ins(path: Path) -> InsLog:
    table = read_csv(path, INS_COLUMNS, ",".join(INS_COLUMNS))
    t = table.ints("timestamp")
    check_increasing(path, t, "timestamps (us)", table.lines)
    vals = table.floats(["northing", "easting", "down", "roll", "pitch", "yaw"])
    status = [r[table.columns.index("ins_status")] for r in table.rows]
    good = np.array([s == "INS_SOLUTION_GOOD" for s in status], dtype=bool)
    if not good.all():
        log.warning("%s: %d of %d rows are not INS_SOLUTION_GOOD and are not used as ground truth",
                    path, int((~good).sum()), len(good))
    return InsLog(t[good], xyzrpy_poses(vals[good]))


@dataclass(frozen=True)
class GpsLog:
    """gps.csv: timestamps_us (N,), northing/easting/down (N, 3), sigma (N, 3) (lat, lon, alt, metres),
    latlon (N, 2) degrees."""

    timestamps_us: np.ndarray
    ned: np.ndarray
    sigma: np.ndarray
    latlon: np.ndarray


def read_gps(path: Path) -> GpsLog:
    need = ["timestamp", "latitude", "longitude", "northing", "easting", "down"]
    table = read_csv(path, need, ",".join(GPS_COLUMNS))
    t = table.ints("timestamp")
    check_increasing(path, t, "timestamps (us)", table.lines)
    ned = table.floats(["northing", "easting", "down"])
    sig_cols = ["latitude_sigma", "longitude_sigma", "altitude_sigma"]
    if all(c in table.columns for c in sig_cols):
        sigma = table.floats(sig_cols)
    else:
        log.warning("%s: no latitude/longitude/altitude_sigma columns, assuming 5 m", path)
        sigma = np.full((len(t), 3), 5.0)
    return GpsLog(t, ned, sigma, table.floats(["latitude", "longitude"]))


def read_vo(path: Path) -> Trajectory:
    """vo.csv chained as the SDK does: abs(source_k) = abs(source_{k-1}) @ T(row k), identity at the
    first row's destination timestamp. Poses T_vo0_stereo, timestamps in seconds."""
    table = read_csv(path, VO_COLUMNS, ",".join(VO_COLUMNS))
    if len(table) == 0:
        raise FileFormatError(path, "at least one row after the header, the file has none")
    src = table.ints("source_timestamp")
    dst = table.ints("destination_timestamp")
    rel = table.floats(["x", "y", "z", "roll", "pitch", "yaw"])
    check_increasing(path, src, "source timestamps (us)", table.lines)
    breaks = np.nonzero(dst[1:] != src[:-1])[0]
    if len(breaks):
        log.warning("%s:%d: destination_timestamp is not the previous row's source_timestamp (%d breaks); "
                    "chaining the rows anyway, as the SDK does", path, table.lines[breaks[0] + 1], len(breaks))
    poses = [np.eye(4)]
    for T in xyzrpy_poses(rel):
        poses.append(poses[-1] @ T)
    stamps = np.concatenate([[dst[0]], src])
    if stamps[1] <= stamps[0]:
        raise FileFormatError(path, "destination_timestamp < source_timestamp in the first row", table.lines[0])
    return Trajectory(stamps * 1e-6, np.stack(poses))
