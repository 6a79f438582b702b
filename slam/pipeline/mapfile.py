"""The session's map on disk: the backend's map store (keyframes, poses, descriptors, thumbnails,
place-model reference, point cloud) under ``<map_dir>/map/``, plus ``session_map.json`` with what
the sessions need besides (which traversal it is, its data root and loader options, the ground
plane axes, and, for evaluation only, the ground-truth alignment of the map frame)."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from slam.datasets.base import Dataset
from slam.errors import MapError
from slam.fileio import atomic_write_json
from slam.pipeline.settings import EffectiveConfig
from slam.pipeline.stages import ProgressFn

log = logging.getLogger(__name__)

META = "session_map.json"
STORE = "map"
COVARIANCES = "graph_covariances.npy"  # (N, 6, 6) marginal covariance of every map pose (the graph stage)


def gt_alignment(poses: np.ndarray, ds: Dataset, depth_m: float | None = None) -> np.ndarray | None:
    """T_gt_map (4, 4): the rigid motion from the map frame to the reference's ground-truth frame.
    Used ONLY to express ground truth in the map frame for evaluation; the sessions never see it.

    Umeyama over view points: each keyframe's camera centre and the points ``depth_m`` (the
    measured scene depth) along its three axes, so the orientations count as much as the scene
    they look at: along a car's kilometres of road the positions decide, along a handheld camera's
    metre in a kitchen the orientations do (positions alone left the 7-Scenes map 8 deg off).
    Without a depth: the keyframe positions alone (a path under 1 m long gives None)."""
    from evo.core.geometry import umeyama_alignment

    from slam.pipeline.adapters import per_frame_gt

    gt = per_frame_gt(ds, len(poses))
    if gt is None:
        return None
    ok = np.isfinite(gt[:, :3, 3]).all(axis=1) & np.isfinite(poses[:, :3, 3]).all(axis=1)
    if ok.sum() < 3:
        return None

    def view_points(P: np.ndarray) -> np.ndarray:  # (3, 4n): centres, then centres + d x each axis
        c = P[:, :3, 3]
        if not depth_m:
            return c.T
        return np.concatenate([c] + [c + depth_m * P[:, :3, i] for i in range(3)]).T

    x, y = view_points(poses[ok]), view_points(gt[ok])
    if not depth_m and np.linalg.norm(np.ptp(x, axis=1)) < 1.0:
        return None
    R, t, _ = umeyama_alignment(x, y, False)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def model_digests(map_dir: Path) -> dict[str, dict[str, Any]]:
    """name -> {bytes, sha256} of the place model's files (``<map_dir>/model/``), as the map
    store records its own (``backend.map_store.file_digests``)."""
    from backend.map_store import file_digests

    return file_digests(Path(map_dir) / "model")


def recorded_model_files(map_dir: Path) -> dict[str, dict[str, Any]] | None:
    """The model digests the saved map recorded (None: unreadable or not recorded)."""
    try:
        return json.loads((Path(map_dir) / META).read_text()).get("model_files")
    except (OSError, ValueError, AttributeError):
        return None


def _check_model_files(map_dir: Path, recorded: dict[str, dict[str, Any]] | None) -> None:
    """MapError naming the first model file that is missing, truncated or altered."""
    if not recorded:
        return  # a map saved before the model was checksummed
    fix = f"rebuild it: delete {Path(map_dir) / 'stages' / 'training.json'} and rerun"
    for name, rec in recorded.items():
        f = Path(map_dir) / "model" / name
        if not f.exists():
            raise MapError(f"{f}: missing from the map; {fix}")
        if f.stat().st_size != rec["bytes"]:
            raise MapError(f"{f}: truncated or altered ({f.stat().st_size} bytes, the map recorded {rec['bytes']}); {fix}")
    now = model_digests(map_dir)
    for name, rec in recorded.items():
        if now[name]["sha256"] != rec["sha256"]:
            raise MapError(f"{Path(map_dir) / 'model' / name}: corrupt (sha256 differs from {META}); {fix}")


def save_session_map(map_dir: Path, ds: Dataset, reference: str, data_root: Path, cfg: EffectiveConfig,
                     poses: np.ndarray, D: np.ndarray, axes: tuple[int, int], loops: list[dict],
                     dataset_options: dict[str, Any], progress: ProgressFn | None = None) -> None:
    from backend.map_store import MapData, PlaceModelRef, save_map
    from backend.point_cloud import build_point_cloud

    from slam.pipeline.scale import load_scale

    thumbs = np.load(map_dir / "thumbnails.npy")
    scale = load_scale(map_dir)
    T_gt_map = gt_alignment(poses, ds, scale.scene_depth_m if scale is not None and scale.measured_depth else None)
    cloud = None
    cp = map_dir / "cloud_points.npy"
    if cp.exists():
        pts = np.load(cp)
        have = np.nonzero(np.isfinite(pts).all(axis=2).any(axis=1))[0]
        if len(have):
            cloud = build_point_cloud([pts[k] for k in have], poses[have], voxel=0.5)
    model_info = json.loads((map_dir / "model" / "place_model.json").read_text())
    data = MapData(
        ids=np.arange(len(poses)),
        timestamps=np.asarray(ds.timestamps, dtype=np.float64),
        poses=poses,
        descriptors=D,
        thumbnails=thumbs,
        place_model=PlaceModelRef("../model/" + model_info.get("file", "place_model.json"), model_info),
        metadata={"reference": reference, "loops": len(loops), "keyframes": "every reference frame"},
        cloud=cloud,
    )
    save_map(map_dir / STORE, data)
    atomic_write_json(map_dir / META, {
        "format": "slam-session-map-v1",
        "reference": reference,
        "data_root": str(data_root),
        "dataset_options": dataset_options,
        "axes": list(axes),
        "frames": int(len(poses)),
        "descriptor": cfg.slam.descriptor.name,
        "descriptor_params": cfg.slam.descriptor.params,
        "place_recognition": cfg.slam.place_recognition.method,
        "ds": cfg.slam.place_recognition.ds,
        "loops": len(loops),
        "T_gt_map": None if T_gt_map is None else T_gt_map.tolist(),
        "gt_poses": None if ds.gt is None else "ground truth of the reference, see gt_poses.npy",
        "model_files": model_digests(map_dir),
    })
    from slam.pipeline.adapters import per_frame_gt

    gt = per_frame_gt(ds, len(poses))
    if gt is not None:
        np.save(map_dir / "gt_poses.npy", gt)  # per keyframe, NaN where not covered


@dataclass
class SessionMap:
    """A loaded map, ready for localization. poses: (N, 4, 4) map frame; descriptors: (N, D)."""

    dir: Path
    reference: str
    data_root: Path
    dataset_options: dict[str, Any]
    poses: np.ndarray
    descriptors: np.ndarray
    thumbnails: np.ndarray | None
    axes: tuple[int, int]
    recognizer: Any
    model_info: dict[str, Any]
    T_gt_map: np.ndarray | None  # evaluation only
    gt_poses: np.ndarray | None  # (N, 4, 4) reference ground truth in its own frame, evaluation only
    # (N, 6, 6) marginal covariance of each map pose from the map's graph (rotation, translation;
    # body frame), or None for a map saved without them
    pose_covariances: np.ndarray | None = None

    def open_reference(self, cfg: EffectiveConfig) -> Dataset:
        from slam.datasets.registry import open_sequence

        return open_sequence(self.reference, self.data_root, **self.dataset_options)


def load_session_map(map_dir: Path, cfg: EffectiveConfig) -> SessionMap:
    from backend.errors import MapFormatError
    from backend.map_store import load_map
    from slam.pipeline.placemodel import load_place_model

    meta_path = Path(map_dir) / META
    if not meta_path.exists():
        raise MapError(f"{map_dir}: not a finished map (no {META}); build it with `slam map --sequence REF`")
    try:
        meta = json.loads(meta_path.read_text())
        meta["axes"], meta["reference"], meta["data_root"]
    except (ValueError, KeyError, TypeError) as exc:
        raise MapError(f"{meta_path}: unreadable ({type(exc).__name__}: {exc}); rebuild the map with `slam map`") from None
    try:
        data = load_map(Path(map_dir) / STORE, cloud=False)  # the session reads no cloud (the viewer its own)
    except MapFormatError as exc:  # the save stage's product: redoing that stage rewrites it
        raise MapError(f"{exc}; rebuild it: delete {Path(map_dir) / 'stages' / 'save.json'} and rerun") from None
    poses = np.asarray(data.poses, dtype=np.float64)
    D = np.asarray(data.descriptors, dtype=np.float32)
    from slam.pipeline.adapters import planar_positions

    axes = (int(meta["axes"][0]), int(meta["axes"][1]))
    _check_model_files(Path(map_dir), meta.get("model_files"))
    rec, info = load_place_model(Path(map_dir) / "model", D, planar_positions(poses, axes))
    gt_path = Path(map_dir) / "gt_poses.npy"
    return SessionMap(
        Path(map_dir), meta["reference"], Path(meta["data_root"]), meta.get("dataset_options") or {},
        poses, D, getattr(data, "thumbnails", None), axes, rec, info,
        None if meta.get("T_gt_map") is None else np.asarray(meta["T_gt_map"], dtype=np.float64),
        _load_optional(gt_path),  # the reference's ground truth per keyframe (evaluation only)
        _load_covariances(Path(map_dir), len(poses)),
    )


def _load_covariances(map_dir: Path, n: int) -> np.ndarray | None:
    """Every map pose's marginal covariance (N, 6, 6), or None for a map saved without them."""
    path = map_dir / COVARIANCES
    c = _load_optional(path)
    if c is not None and (c.shape != (n, 6, 6) or not np.all(np.isfinite(c))):
        raise MapError(f"{path}: expected ({n}, 6, 6) finite covariances, got {c.shape}; rebuild the map with `slam map`")
    return c


def _load_optional(path: Path) -> np.ndarray | None:
    """An optional array of the map folder: None when absent; a damaged one is a MapError."""
    if not path.exists():
        return None
    try:
        return np.load(path)
    except (ValueError, OSError, EOFError) as exc:
        raise MapError(f"{path}: unreadable ({exc}); rebuild the map with `slam map`") from None
