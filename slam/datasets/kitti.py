"""KITTI odometry: one sequence folder (``sequences/NN``) with rectified stereo images.

Layout: ``image_0|image_l`` and ``image_1|image_r`` (grey), ``image_2``/``image_3`` (colour),
``calib.txt`` (``P0: ...`` .. ``P3: ...`` and ``Tr: ...``, or bare rows of 12 numbers in the order
P0 P1 P2 P3 Tr), ``times.txt`` (seconds; 10 Hz assumed when absent), ground truth ``poses.txt``,
``poses/NN.txt`` or the benchmark's ``../../poses/NN.txt`` (12 numbers a row, T_world_cam0), and
``velodyne/NNNNNN.bin`` (float32 x y z reflectance).

Frames: ``left``/``right`` are (H, W) uint8 grey (or (H, W, 3) RGB with ``colour=True``);
``points`` is the (N, 3) float64 Velodyne cloud IN THE VELODYNE FRAME (x forward, y left, z up);
``dataset.T_cam_velo`` (4, 4) maps it into the left grey camera (cam0) frame. Ground truth is the
pose of the rig's left camera: cam0, or cam2 (T_world_cam2 = T_world_cam0 @ T_cam0_cam2) for colour.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from frontend.base import CameraModel, StereoRig
from slam.datasets.common import (
    BadFrameError,
    FileDataset,
    FrameRecord,
    check_increasing,
    list_images,
    parse_floats,
    read_image,
    require_dir,
    require_file,
    text_lines,
)
from slam.datasets.registry import LoaderInfo, SequenceInfo, register_loader, register_sequence
from slam.errors import DatasetError, FileFormatError
from slam.trajectory_io import read_kitti

log = logging.getLogger(__name__)

URL = "https://www.cvlibs.net/datasets/kitti/eval_odometry.php"
LAYOUT = ("sequences/NN/{image_0|image_l, image_1|image_r[, image_2, image_3]}/NNNNNN.png, calib.txt "
          "(P0..P3, Tr), [times.txt], [poses.txt | poses/NN.txt | ../../poses/NN.txt], [velodyne/NNNNNN.bin]")
DEFAULT_RATE_HZ = 10.0
_CALIB_ORDER = ("P0", "P1", "P2", "P3", "Tr")


def read_calib(path: Path) -> dict[str, np.ndarray]:
    """calib.txt -> name -> (3, 4) matrix. Accepts ``P0: ...`` rows or bare rows in KITTI order."""
    out: dict[str, np.ndarray] = {}
    bare = 0
    for n, line in text_lines(path):
        key, sep, rest = line.partition(":")
        if sep:
            key = key.strip()
        else:
            if bare >= len(_CALIB_ORDER):
                raise FileFormatError(path, "at most 5 unnamed rows (P0 P1 P2 P3 Tr)", n, line)
            key, rest = _CALIB_ORDER[bare], line
            bare += 1
        out[key] = parse_floats(path, n, rest, 12, f"{key}: row-major 3x4 matrix").reshape(3, 4)
    for need in ("P0", "P1"):
        if need not in out:
            raise FileFormatError(path, f"a {need} row (3x4 projection matrix of camera {need[1]})")
    return out


def _camera(P: np.ndarray, size: tuple[int, int]) -> CameraModel:
    return CameraModel(P[:, :3].copy(), int(size[0]), int(size[1]))


def _T_cam0_cami(P: np.ndarray) -> np.ndarray:
    """Pose of rectified camera i in cam0: P_i = K [I | t_i] with t_i = K^-1 P_i[:, 3], centre -t_i."""
    T = np.eye(4)
    T[:3, 3] = -np.linalg.solve(P[:, :3], P[:, 3])
    return T


def _find_poses(root: Path) -> Path | None:
    for cand in (root / "poses.txt", root / "poses" / f"{root.name}.txt",
                 root.parent.parent / "poses" / f"{root.name}.txt"):
        if cand.is_file():
            return cand
    return None


def _image_dirs(root: Path, colour: bool | None) -> tuple[Path, Path, bool]:
    grey = [(root / a, root / b) for a, b in (("image_0", "image_1"), ("image_l", "image_r"))]
    grey = [(l, r) for l, r in grey if l.is_dir()]
    col = (root / "image_2", root / "image_3")
    if colour is None:
        colour = not grey and col[0].is_dir()
    if colour:
        if not col[0].is_dir():
            raise DatasetError(f"{root}: colour=True but there is no image_2/ folder; expected layout: {LAYOUT}")
        return col[0], col[1], True
    if not grey:
        raise DatasetError(f"{root}: no image_0/ or image_l/ folder of left images; expected layout: {LAYOUT}; "
                           f"the dataset is published at {URL}")
    return grey[0][0], grey[0][1], False


def _image_size(images: list[Path], on_bad_frame: str) -> tuple[int, int]:
    """(height, width) of the first readable image (the first one, unless frames may be skipped)."""
    for p in images if on_bad_frame == "skip" else images[:1]:
        try:
            return read_image(p, "grey").shape[:2]
        except BadFrameError:
            continue
    return read_image(images[0], "grey").shape[:2]  # none readable: raise naming the first


class KittiDataset(FileDataset):
    """A KITTI odometry sequence. Extra attributes: calib (name -> 3x4), T_cam_velo (4, 4) or None,
    poses_file / times_file (the files used, or None)."""

    def __init__(self, root: Path, name: str, condition: str, colour: bool | None, on_bad_frame: str,
                 rate_hz: float) -> None:
        require_dir(root, LAYOUT, URL)
        left_dir, right_dir, self.colour = _image_dirs(root, colour)
        calib_path = require_file(root / "calib.txt", "KITTI calibration calib.txt", LAYOUT, URL)
        self.calib = read_calib(calib_path)
        kl, kr = ("P2", "P3") if self.colour else ("P0", "P1")
        for k in (kl, kr):
            if k not in self.calib:
                raise FileFormatError(calib_path, f"a {k} row (needed for the {'colour' if self.colour else 'grey'} pair)")
        lefts = list_images(left_dir)
        if not lefts:
            raise DatasetError(f"{left_dir}: no images; expected layout: {LAYOUT}")
        self.times_file = root / "times.txt" if (root / "times.txt").is_file() else None
        if self.times_file is not None:
            t = np.array([parse_floats(self.times_file, n, s, 1, "one timestamp in seconds")[0]
                          for n, s in text_lines(self.times_file)])
            if len(t) != len(lefts):
                raise FileFormatError(self.times_file, f"{len(lefts)} timestamps (one per image of {left_dir.name}/), "
                                                      f"found {len(t)}")
            check_increasing(self.times_file, t)
        else:
            log.info("%s: no times.txt, assuming %.1f Hz", root, rate_hz)
            t = np.arange(len(lefts), dtype=np.float64) / rate_hz
        self.poses_file = _find_poses(root)
        gt_poses = None
        T_c0_left = _T_cam0_cami(self.calib[kl])
        if self.poses_file is not None:
            traj = read_kitti(self.poses_file)
            if len(traj) != len(lefts):
                raise FileFormatError(self.poses_file, f"{len(lefts)} poses (one per image of {left_dir.name}/), "
                                                       f"found {len(traj)}")
            gt_poses = list(traj.poses @ T_c0_left)
        self.T_cam_velo = None
        if "Tr" in self.calib:
            self.T_cam_velo = np.vstack([self.calib["Tr"], [0, 0, 0, 1]])
        velo_dir = root / "velodyne"
        records = []
        for i, lp in enumerate(lefts):
            files = {"left": lp, "right": right_dir / lp.name}
            extra = {}
            if velo_dir.is_dir():
                extra["velodyne"] = velo_dir / (lp.stem + ".bin")
            records.append(FrameRecord(int(lp.stem) if lp.stem.isdigit() else i, float(t[i]), files, extra))
        h, w = _image_size(lefts, on_bad_frame)
        left = _camera(self.calib[kl], (w, h))
        T_left_right = np.linalg.inv(T_c0_left) @ _T_cam0_cami(self.calib[kr])
        right = _camera(self.calib[kr], (w, h))
        rig = StereoRig(left, right, T_left_right, np.eye(4), 1.0, True)
        self.root = root
        super().__init__(name, condition, records, rig, on_bad_frame, gt_poses)
        if self.rig.baseline <= 0 or T_left_right[0, 3] <= 0:
            raise FileFormatError(calib_path, f"{kr}[0,3] < 0 (the right camera at +x of the left one)")

    def _load_images(self, rec: FrameRecord) -> dict[str, np.ndarray]:
        mode = "colour" if self.colour else "grey"
        return {k: read_image(p, mode) for k, p in rec.files.items()}

    def _load_points(self, rec: FrameRecord) -> np.ndarray | None:
        scan = self.read_velodyne(rec)
        return None if scan is None else scan[:, :3].astype(np.float64)

    def read_velodyne(self, rec: FrameRecord | int) -> np.ndarray | None:
        """(N, 4) float32 x y z reflectance in the Velodyne frame, or None without velodyne/."""
        if isinstance(rec, int):
            rec = self.record(rec)
        path = rec.extra.get("velodyne")
        if path is None:
            return None
        if not path.is_file():
            raise BadFrameError(path, "Velodyne scan file is missing")
        raw = np.fromfile(path, dtype=np.float32)
        if raw.size % 4:
            raise BadFrameError(path, f"expected float32 x y z r records (a multiple of 16 bytes), got {raw.nbytes} bytes")
        return raw.reshape(-1, 4)

    @property
    def sensors(self) -> tuple[str, ...]:
        return ("left", "right")


def open_kitti(path: Path | str, name: str | None = None, condition: str = "", colour: bool | None = None,
               on_bad_frame: str = "raise", rate_hz: float = DEFAULT_RATE_HZ) -> KittiDataset:
    """Open a KITTI odometry sequence folder. colour: None = grey when image_0/image_l exists."""
    root = Path(path)
    return KittiDataset(root, name or root.name, condition, colour, on_bad_frame, rate_hz)


register_loader(LoaderInfo("kitti", open_kitti, "KITTI odometry sequence (stereo, poses, velodyne)", LAYOUT, URL))
# The benchmark's training sequences (those with ground truth), as its download unpacks them:
# <root>/kitti/sequences/NN with the poses in <root>/kitti/poses/NN.txt.
for _n in range(11):
    register_sequence(SequenceInfo(f"kitti-{_n:02d}", "kitti", f"kitti/sequences/{_n:02d}", "day",
                                   options={"name": f"kitti-{_n:02d}", "condition": "day"}))
