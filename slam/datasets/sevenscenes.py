"""Microsoft 7-Scenes: one sequence folder of RGB-D frames.

Layout: ``frame-NNNNNN.color.png|jpg`` (640x480 colour), ``frame-NNNNNN.depth.png`` (uint16
millimetres, 65535 = invalid), ``frame-NNNNNN.pose.txt`` (4x4 camera-to-world), optional
``camera-intrinsics.txt`` (3x3 K; 7-Scenes publishes fx = fy = 585, cx = 320, cy = 240, used when
the file is absent). Frames were recorded at 30 Hz: the timestamp is frame number / 30, taken from
the file name, so a subsampled copy (every 2nd frame) keeps true times.

Frames: ``rgb`` (480, 640, 3) RGB uint8, ``depth`` (480, 640) float32 metres, 0 = invalid.
Caveat: 7-Scenes' depth and colour cameras are NOT registered to each other (a few pixels apart);
as the dataset's own tools and the shared data README do, both use the colour intrinsics, so depth
is only approximately aligned with colour. Ground truth is the pose file (T_world_cam).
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
    depth_to_metres,
    parse_floats,
    read_image,
    require_dir,
    text_lines,
)
from slam.datasets.registry import LoaderInfo, register_loader
from slam.errors import DatasetError, FileFormatError

log = logging.getLogger(__name__)

URL = "https://www.microsoft.com/en-us/research/project/rgb-d-dataset-7-scenes/"
LAYOUT = ("frame-NNNNNN.color.png|jpg, frame-NNNNNN.depth.png (uint16 mm), frame-NNNNNN.pose.txt (4x4 "
          "camera-to-world), [camera-intrinsics.txt]")
RATE_HZ = 30.0
FX = FY = 585.0
CX, CY = 320.0, 240.0
WIDTH, HEIGHT = 640, 480
DEPTH_INVALID = 65535
_FRAME = re.compile(r"^frame-(\d+)\.color\.(png|jpg)$")


def read_matrix(path: Path, rows: int, what: str) -> np.ndarray:
    """A whitespace-separated ``rows`` x ``rows`` matrix file."""
    vals = [parse_floats(path, n, line, rows, what) for n, line in text_lines(path)]
    if len(vals) != rows:
        raise FileFormatError(path, f"{rows} rows of {rows} numbers ({what}), found {len(vals)} rows")
    return np.stack(vals)


def _read_pose(path: Path) -> np.ndarray | None:
    """4x4 camera-to-world; None (no ground truth for that frame) when the file is missing or holds
    non-finite values, as some 7-Scenes frames do."""
    if not path.is_file():
        return None
    rows = []
    for n, line in text_lines(path):
        parts = line.split()
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise FileFormatError(path, "4 numbers per row (4x4 camera-to-world pose)", n, line) from None
        if len(parts) != 4:
            raise FileFormatError(path, "4 numbers per row (4x4 camera-to-world pose)", n, line)
    if len(rows) != 4:
        raise FileFormatError(path, f"4 rows (4x4 camera-to-world pose), found {len(rows)}")
    T = np.array(rows)
    if not np.all(np.isfinite(T)):
        log.warning("%s: non-finite pose, that frame has no ground truth", path)
        return None
    return T


class SevenScenesDataset(FileDataset):
    """A 7-Scenes sequence; ``rig`` is the colour camera (left), depth_scale 1 (depth in metres)."""

    def __init__(self, root: Path, name: str, condition: str, on_bad_frame: str, K: np.ndarray | None) -> None:
        require_dir(root, LAYOUT, URL)
        found = []
        for p in root.iterdir():
            m = _FRAME.match(p.name)
            if m:
                found.append((int(m.group(1)), p))
        if not found:
            seqs = sorted(p.name for p in root.glob("seq-*") if p.is_dir())
            hint = f" (it holds {', '.join(seqs)}: open one of those)" if seqs else ""
            raise DatasetError(f"{root}: no frame-NNNNNN.color.png|jpg files{hint}; expected layout: {LAYOUT}; "
                               f"the dataset is published at {URL}")
        found.sort()
        numbers = [n for n, _ in found]
        if len(set(numbers)) != len(numbers):
            raise DatasetError(f"{root}: the same frame number appears as both .color.png and .color.jpg")
        intr = root / "camera-intrinsics.txt"
        if K is None and intr.is_file():
            K = read_matrix(intr, 3, "3x3 camera intrinsics")
        elif K is None:
            log.info("%s: no camera-intrinsics.txt, using the published 7-Scenes intrinsics", root)
            K = np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1.0]])
        records, poses = [], []
        for num, color in found:
            stem = f"frame-{num:06d}"
            files = {"rgb": color, "depth": root / f"{stem}.depth.png"}
            records.append(FrameRecord(num, num / RATE_HZ, files, {"pose": root / f"{stem}.pose.txt"}))
            poses.append(_read_pose(root / f"{stem}.pose.txt"))
        cam = CameraModel(np.asarray(K, dtype=np.float64), WIDTH, HEIGHT)
        self.root = root
        super().__init__(name, condition, records, StereoRig(cam, None, depth_scale=1.0, depth_registered=False), on_bad_frame,
                         poses if any(p is not None for p in poses) else None)

    def _load_images(self, rec: FrameRecord) -> dict[str, np.ndarray]:
        rgb = read_image(rec.files["rgb"], "colour")
        raw = read_image(rec.files["depth"], "unchanged")
        return {"rgb": rgb, "depth": depth_to_metres(raw, rec.files["depth"], 1000.0, DEPTH_INVALID)}

    @property
    def sensors(self) -> tuple[str, ...]:
        return ("rgb", "depth")


def open_sevenscenes(path: Path | str, name: str | None = None, condition: str = "",
                     on_bad_frame: str = "raise", K: np.ndarray | None = None) -> SevenScenesDataset:
    """Open a 7-Scenes sequence folder (e.g. ``redkitchen/seq-01``). K overrides the intrinsics."""
    root = Path(path)
    return SevenScenesDataset(root, name or root.name, condition, on_bad_frame, K)


register_loader(LoaderInfo("7scenes", open_sevenscenes, "Microsoft 7-Scenes RGB-D sequence (colour, depth, pose)",
                           LAYOUT, URL))
