"""EuRoC MAV (ASL layout): stereo grey images, undistorted and stereo-rectified on load.

Layout (the sequence folder, or its ``mav0``): ``mav0/cam0|cam1/data.csv`` (``#timestamp [ns],filename``)
with ``data/<ns>.png`` and ``sensor.yaml`` (pinhole ``intrinsics [fu, fv, cu, cv]``,
``radial-tangential`` ``distortion_coefficients [k1, k2, p1, p2]``, ``resolution [w, h]``, ``T_BS``
the camera's pose in the body/IMU frame), and ``mav0/state_groundtruth_estimate0/data.csv``
(ns, position, quaternion w x y z, ...: T_world_body at 200 Hz).

Rectification (cv2.stereoRectify, zero disparity, alpha 0; remap tables computed once per dataset):
the rig is the rectified pinhole pair (right at +baseline along x), ``left``/``right`` are (480, 752)
uint8 rectified images, and ground truth is the pose of the RECTIFIED left camera:
T_world_cam = T_world_body @ T_BS_cam0 @ R_rect^T, interpolated to each image time. With
``rectify=False`` images are raw and the rig carries the distortion (rectified=False).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from frontend.base import CameraModel, StereoRig
from slam.datasets.common import (
    BadFrameError,
    FileDataset,
    FrameRecord,
    check_increasing,
    poses_at,
    read_csv,
    read_image,
    require_dir,
    require_file,
)
from slam.datasets.registry import LoaderInfo, SequenceInfo, register_loader, register_sequence
from slam.errors import DatasetError, FileFormatError
from slam.geometry import Trajectory
from slam.trajectory_io import read_euroc

log = logging.getLogger(__name__)

URL = "https://projects.asl.ethz.ch/datasets/doku.php?id=kmavvisualinertialdatasets"
LAYOUT = ("mav0/cam0/{data.csv, sensor.yaml, data/<ns>.png}, mav0/cam1/{...}, "
          "[mav0/state_groundtruth_estimate0/data.csv]")
GT_MAX_GAP_S = 0.05  # ground truth is 200 Hz; never interpolate across a longer dropout


@dataclass(frozen=True)
class EurocCamera:
    """One camera's sensor.yaml: K (3, 3), dist (4,) k1 k2 p1 p2, size (w, h), T_BS (4, 4)."""

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    T_BS: np.ndarray


def _yaml(path: Path) -> dict:
    import yaml

    text = path.read_text()
    if text.startswith("%YAML:1.0"):  # OpenCV-style header, not valid for PyYAML
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise FileFormatError(path, f"YAML ({exc.__class__.__name__})", None if line is None else line + 1) from None
    if not isinstance(data, dict):
        raise FileFormatError(path, "a YAML mapping of sensor fields")
    return data


def _numbers(path: Path, data: dict, key: str, count: int) -> np.ndarray:
    val = data.get(key)
    if isinstance(val, dict):
        val = val.get("data")
    try:
        arr = np.asarray(val, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.size != count or not np.all(np.isfinite(arr)):
        raise FileFormatError(path, f"'{key}' with {count} numbers", got=None if val is None else str(val))
    return arr


def read_sensor_yaml(path: Path) -> EurocCamera:
    data = _yaml(path)
    model = data.get("camera_model", "pinhole")
    dist_model = data.get("distortion_model", "radial-tangential")
    if model != "pinhole" or dist_model not in ("radial-tangential", "radtan"):
        raise FileFormatError(path, "camera_model 'pinhole' with distortion_model 'radial-tangential'",
                              got=f"{model} / {dist_model}")
    fu, fv, cu, cv = _numbers(path, data, "intrinsics", 4)
    w, h = _numbers(path, data, "resolution", 2)
    raw = data.get("distortion_coefficients", [])
    try:
        d = np.asarray(raw, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise FileFormatError(path, "'distortion_coefficients' as numbers [k1, k2, p1, p2]", got=str(raw)) from None
    if d.size not in (4, 5) or not np.all(np.isfinite(d)):
        raise FileFormatError(path, "'distortion_coefficients' [k1, k2, p1, p2]", got=str(d.tolist()))
    T_BS = _numbers(path, data, "T_BS", 16).reshape(4, 4)
    K = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]])
    return EurocCamera(K, d, int(w), int(h), T_BS)


@dataclass(frozen=True)
class Rectification:
    """Rectified pair: R1 (3, 3) rotates cam0 rays into the rectified left frame; P1, P2 (3, 4)."""

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    maps_left: tuple
    maps_right: tuple

    @property
    def baseline(self) -> float:
        return float(-self.P2[0, 3] / self.P2[0, 0])


def rectify(c0: EurocCamera, c1: EurocCamera) -> Rectification:
    import cv2

    T_c1_c0 = np.linalg.inv(c1.T_BS) @ c0.T_BS  # maps cam0 points into cam1
    size = (c0.width, c0.height)
    R1, R2, P1, P2, _Q, _r1, _r2 = cv2.stereoRectify(c0.K, c0.dist, c1.K, c1.dist, size, T_c1_c0[:3, :3],
                                                      T_c1_c0[:3, 3], flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    ml = cv2.initUndistortRectifyMap(c0.K, c0.dist, R1, P1, size, cv2.CV_16SC2)
    mr = cv2.initUndistortRectifyMap(c1.K, c1.dist, R2, P2, size, cv2.CV_16SC2)
    return Rectification(R1, R2, P1, P2, ml, mr)


def _mav0(root: Path) -> Path:
    if (root / "mav0").is_dir():
        return root / "mav0"
    if (root / "cam0").is_dir():
        return root
    raise DatasetError(f"{root}: no mav0/ (or cam0/) folder; expected layout: {LAYOUT}; "
                       f"the dataset is published at {URL}")


def _camera_rows(cam_dir: Path) -> tuple[np.ndarray, list[str], list[int]]:
    csv = require_file(cam_dir / "data.csv", "EuRoC camera index", LAYOUT, URL)
    table = read_csv(csv, [], "#timestamp [ns],filename")
    if len(table.columns) < 2:
        raise FileFormatError(csv, "a header '#timestamp [ns],filename'", 1, ",".join(table.columns))
    stamps = table.ints(table.columns[0])
    check_increasing(csv, stamps, "image timestamps", table.lines)
    return stamps, [r[1] for r in table.rows], table.lines


class EurocDataset(FileDataset):
    """An EuRoC sequence. Extra attributes: cam0, cam1 (EurocCamera), rect (Rectification or None)."""

    def __init__(self, root: Path, name: str, condition: str, on_bad_frame: str, rectify_images: bool) -> None:
        require_dir(root, LAYOUT, URL)
        mav0 = _mav0(root)
        self.cam0 = read_sensor_yaml(require_file(mav0 / "cam0" / "sensor.yaml", "cam0 calibration", LAYOUT, URL))
        self.cam1 = read_sensor_yaml(require_file(mav0 / "cam1" / "sensor.yaml", "cam1 calibration", LAYOUT, URL))
        t0, names0, _ = _camera_rows(mav0 / "cam0")
        t1, names1, _ = _camera_rows(mav0 / "cam1")
        right_of = dict(zip(t1.tolist(), names1))
        records = []
        for k, (ts, fn) in enumerate(zip(t0.tolist(), names0)):
            right = mav0 / "cam1" / "data" / right_of.get(ts, fn)  # hardware-synced: same stamp, same name
            records.append(FrameRecord(k, ts * 1e-9, {"left": mav0 / "cam0" / "data" / fn, "right": right},
                                       {"ns": ts}))
        self.rect = rectify(self.cam0, self.cam1) if rectify_images else None
        if self.rect is not None:
            b = self.rect.baseline
            if b <= 0:
                raise DatasetError(f"{mav0}: rectified baseline {b:.4f} m <= 0: cam1 is not right of cam0")
            left = CameraModel(self.rect.P1[:, :3].copy(), self.cam0.width, self.cam0.height)
            right = CameraModel(self.rect.P2[:, :3].copy(), self.cam1.width, self.cam1.height)
            T_lr = np.eye(4)
            T_lr[0, 3] = b
            T_body_left = self.cam0.T_BS @ _rot4(self.rect.R1.T)
            rig = StereoRig(left, right, T_lr, T_body_left, 1.0, True)
        else:
            T_body_left = self.cam0.T_BS
            left = CameraModel(self.cam0.K, self.cam0.width, self.cam0.height, self.cam0.dist)
            right = CameraModel(self.cam1.K, self.cam1.width, self.cam1.height, self.cam1.dist)
            rig = StereoRig(left, right, np.linalg.inv(self.cam0.T_BS) @ self.cam1.T_BS, T_body_left, 1.0, False)
        gt_poses = None
        gt_dir = mav0 / "state_groundtruth_estimate0"
        if (gt_dir / "data.csv").is_file():
            body = read_euroc(gt_dir / "data.csv")
            gt_yaml = gt_dir / "sensor.yaml"
            meta = _yaml(gt_yaml) if gt_yaml.is_file() else {}
            if "T_BS" in meta:  # the estimate's own sensor frame in the body (identity in EuRoC)
                T_BS_gt = _numbers(gt_yaml, meta, "T_BS", 16).reshape(4, 4)
                body = Trajectory(body.timestamps, body.poses @ np.linalg.inv(T_BS_gt))
            gt_poses = [None if T is None else T @ T_body_left
                        for T in poses_at(body, np.array([r.timestamp for r in records]), GT_MAX_GAP_S)]
            n_gt = sum(T is not None for T in gt_poses)
            if n_gt < len(records):
                log.info("%s: %d of %d images have ground truth (the rest lie outside its time span)",
                         gt_dir / "data.csv", n_gt, len(records))
        else:
            log.info("%s: no state_groundtruth_estimate0/data.csv, no ground truth", mav0)
        self.root = root
        super().__init__(name, condition, records, rig, on_bad_frame, gt_poses)

    def _load_images(self, rec: FrameRecord) -> dict[str, np.ndarray]:
        left = read_image(rec.files["left"], "grey")
        right = read_image(rec.files["right"], "grey")
        if self.rect is None:
            return {"left": left, "right": right}
        import cv2

        for img, cam, path in ((left, self.cam0, rec.files["left"]), (right, self.cam1, rec.files["right"])):
            if img.shape != (cam.height, cam.width):
                raise BadFrameError(path, f"expected a {cam.width}x{cam.height} image (sensor.yaml resolution), "
                                          f"got {img.shape[1]}x{img.shape[0]}")
        return {"left": cv2.remap(left, *self.rect.maps_left, cv2.INTER_LINEAR),
                "right": cv2.remap(right, *self.rect.maps_right, cv2.INTER_LINEAR)}

    @property
    def sensors(self) -> tuple[str, ...]:
        return ("left", "right")


def _rot4(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


def open_euroc(path: Path | str, name: str | None = None, condition: str = "", on_bad_frame: str = "raise",
               rectify: bool = True) -> EurocDataset:
    """Open an EuRoC sequence (the folder holding mav0/, or mav0/ itself)."""
    root = Path(path)
    nm = name or (root.parent.name if root.name == "mav0" else root.name)
    return EurocDataset(root, nm, condition, on_bad_frame, rectify)


register_loader(LoaderInfo("euroc", open_euroc, "EuRoC MAV stereo (ASL layout), rectified on load", LAYOUT, URL))
# The eleven published sequences, under the folder names of their zip files: <root>/euroc/MH_01_easy/mav0.
SEQUENCES = ("MH_01_easy", "MH_02_easy", "MH_03_medium", "MH_04_difficult", "MH_05_difficult", "V1_01_easy",
             "V1_02_medium", "V1_03_difficult", "V2_01_easy", "V2_02_medium", "V2_03_difficult")
for _folder in SEQUENCES:
    _name = "euroc-" + _folder.split("_")[0].lower() + _folder.split("_")[1]  # MH_01_easy -> euroc-mh01
    register_sequence(SequenceInfo(_name, "euroc", f"euroc/{_folder}", options={"name": _name}))
