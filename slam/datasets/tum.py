"""TUM RGB-D: ``rgb.txt`` / ``depth.txt`` (``timestamp filename`` lines), ``groundtruth.txt`` (TUM poses).

A frame is a colour image and the depth image nearest in time (slam.geometry.associate, at most
``max_diff`` = 0.02 s apart, as the benchmark's associate.py); colour images without a depth partner
are not frames (their number is logged). Ground truth is associated the same way (T_world_cam of the
colour camera; frames without a pose within max_diff have none).

Frames: ``rgb`` (480, 640, 3) RGB uint8 as recorded (fr1/fr2 are distorted: the rig's CameraModel
carries the published distortion k1 k2 p1 p2 k3), ``depth`` (480, 640) float32 metres (png / 5000,
0 = invalid); depth is registered to the colour camera by the dataset.
Intrinsics: the published Freiburg 1/2/3 values, chosen from the sequence folder name
(``freiburg1`` / ``fr1`` ...) or ``freiburg=`` or overridden by ``camera=(fx, fy, cx, cy[, k1, k2, p1, p2, k3])``.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from frontend.base import CameraModel, StereoRig
from slam.datasets.common import (
    FileDataset,
    FrameRecord,
    check_increasing,
    depth_to_metres,
    read_image,
    require_dir,
    require_file,
    text_lines,
)
from slam.datasets.registry import LoaderInfo, SequenceInfo, register_loader, register_sequence
from slam.errors import DatasetError, FileFormatError
from slam.geometry import associate
from slam.trajectory_io import read_tum

log = logging.getLogger(__name__)

URL = "https://cvg.cit.tum.de/data/datasets/rgbd-dataset"
LAYOUT = "rgb.txt, depth.txt ('timestamp filename' lines), rgb/*.png, depth/*.png (uint16, 5000 per metre), [groundtruth.txt]"
DEPTH_PER_METRE = 5000.0
MAX_DIFF_S = 0.02
# Published calibration of the Kinect colour cameras (fx fy cx cy k1 k2 p1 p2 k3).
FREIBURG = {
    "fr1": (517.3, 516.5, 318.6, 255.3, 0.2624, -0.9531, -0.0054, 0.0026, 1.1633),
    "fr2": (520.9, 521.0, 325.1, 249.7, 0.2312, -0.7849, -0.0033, -0.0001, 0.9172),
    "fr3": (535.4, 539.2, 320.1, 247.6, 0.0, 0.0, 0.0, 0.0, 0.0),
}
_FR = re.compile(r"(?:freiburg|fr)([123])")


def read_file_list(path: Path) -> tuple[np.ndarray, list[str], list[int]]:
    """``timestamp filename`` lines -> (N,) seconds, names, 1-based line numbers."""
    stamps, names, lines = [], [], []
    for n, line in text_lines(path):
        parts = line.split()
        if len(parts) != 2:
            raise FileFormatError(path, "'timestamp filename' per line", n, line)
        try:
            stamps.append(float(parts[0]))
        except ValueError:
            raise FileFormatError(path, "a timestamp in seconds then a file name", n, line) from None
        names.append(parts[1])
        lines.append(n)
    if not stamps:
        raise FileFormatError(path, "at least one 'timestamp filename' line, the file has none")
    t = np.array(stamps)
    check_increasing(path, t, "timestamps", lines)
    return t, names, lines


def freiburg_camera(root: Path, freiburg: str | None, camera) -> CameraModel:
    if camera is not None:
        vals = np.asarray(camera, dtype=np.float64).reshape(-1)
        if vals.size not in (4, 8, 9):
            raise DatasetError(f"camera= must be (fx, fy, cx, cy) or with k1 k2 p1 p2 [k3], got {vals.size} values")
    else:
        key = freiburg
        if key is None:
            m = _FR.search(root.name.lower())
            key = f"fr{m.group(1)}" if m else None
        if key not in FREIBURG:
            raise DatasetError(f"{root}: cannot tell the TUM camera (no 'freiburg1|2|3' or 'fr1|2|3' in the folder "
                               f"name): give freiburg='fr1'|'fr2'|'fr3' or camera=(fx, fy, cx, cy); see {URL}")
        vals = np.array(FREIBURG[key])
    cam = CameraModel.from_params(*vals[:4], 640, 480)
    dist = np.zeros(5)
    dist[: vals.size - 4] = vals[4:]
    return CameraModel(cam.K, 640, 480, dist)


class TumDataset(FileDataset):
    """A TUM RGB-D sequence; ``rig.left`` is the colour camera; ``unmatched_rgb`` counts colour
    images left out for lack of a depth image within max_diff."""

    def __init__(self, root: Path, name: str, condition: str, on_bad_frame: str, freiburg: str | None,
                 camera, max_diff: float) -> None:
        require_dir(root, LAYOUT, URL)
        t_rgb, rgb, _ = read_file_list(require_file(root / "rgb.txt", "TUM rgb.txt", LAYOUT, URL))
        t_d, dep, _ = read_file_list(require_file(root / "depth.txt", "TUM depth.txt", LAYOUT, URL))
        cam = freiburg_camera(root, freiburg, camera)
        pairs = associate(t_rgb, t_d, max_diff)
        self.unmatched_rgb = len(t_rgb) - len(pairs)
        if self.unmatched_rgb:
            log.info("%s: %d of %d colour images have no depth image within %.3f s and are not frames",
                     root, self.unmatched_rgb, len(t_rgb), max_diff)
        if len(pairs) == 0:
            raise DatasetError(f"{root}: no colour image of rgb.txt has a depth image of depth.txt within {max_diff} s")
        records = [FrameRecord(int(a), float(t_rgb[a]), {"rgb": root / rgb[a], "depth": root / dep[b]},
                               {"depth_time": float(t_d[b])}) for a, b in zip(pairs.a, pairs.b)]
        gt_poses = None
        gt_path = root / "groundtruth.txt"
        if gt_path.is_file():
            gt = read_tum(gt_path)
            t_frames = np.array([r.timestamp for r in records])
            g = associate(t_frames, gt.timestamps, max_diff)
            gt_poses = [None] * len(records)
            for a, b in zip(g.a, g.b):
                gt_poses[a] = gt.poses[b]
        self.root = root
        super().__init__(name, condition, records, StereoRig(cam, None, depth_scale=1.0), on_bad_frame, gt_poses)

    def _load_images(self, rec: FrameRecord) -> dict[str, np.ndarray]:
        rgb = read_image(rec.files["rgb"], "colour")
        depth = depth_to_metres(read_image(rec.files["depth"], "unchanged"), rec.files["depth"], DEPTH_PER_METRE)
        return {"rgb": rgb, "depth": depth}

    @property
    def sensors(self) -> tuple[str, ...]:
        return ("rgb", "depth")


def open_tum(path: Path | str, name: str | None = None, condition: str = "", on_bad_frame: str = "raise",
             freiburg: str | None = None, camera=None, max_diff: float = MAX_DIFF_S) -> TumDataset:
    """Open a TUM RGB-D sequence folder (e.g. rgbd_dataset_freiburg1_xyz)."""
    root = Path(path)
    return TumDataset(root, name or root.name, condition, on_bad_frame, freiburg, camera, max_diff)


register_loader(LoaderInfo("tum", open_tum, "TUM RGB-D sequence (colour, depth, ground truth)", LAYOUT, URL))
# A few of the benchmark's common sequences, under their published folder names (<root>/tum/<folder>); any
# other one opens as tum:PATH.
SEQUENCES = {
    "tum-fr1-xyz": "rgbd_dataset_freiburg1_xyz",
    "tum-fr1-desk": "rgbd_dataset_freiburg1_desk",
    "tum-fr1-room": "rgbd_dataset_freiburg1_room",
    "tum-fr2-xyz": "rgbd_dataset_freiburg2_xyz",
    "tum-fr2-desk": "rgbd_dataset_freiburg2_desk",
    "tum-fr3-office": "rgbd_dataset_freiburg3_long_office_household",
}
for _name, _folder in SEQUENCES.items():
    register_sequence(SequenceInfo(_name, "tum", f"tum/{_folder}", options={"name": _name}))
