"""The map store: keyframes, their descriptors and features, the place model's reference and the
point-cloud map, saved as one folder with a format version.

Layout of a map folder::

    map.json      format_version, counts, place_model, metadata, image_paths, and the byte size and
                  sha256 of every other file (so a truncated or corrupted file is caught on load)
    map.npz       ids (N,) int64, timestamps (N,) float64, poses (N, 4, 4) float64,
                  descriptors (N, D) float32, thumbnails (N, h, w) uint8 (optional)
    features.npz  per keyframe k: k{k}_keypoints (M, 2), k{k}_descriptors (M, F), k{k}_points3d (M, 3)
    cloud.ply     the point-cloud map (optional)

Saving writes a sibling temp folder and swaps it in with os.replace, so a crash never leaves a
half-written map under the final name.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.errors import MapFormatError
from backend.point_cloud import PointCloudData

log = logging.getLogger(__name__)

FORMAT_VERSION = 1


@dataclass
class KeyframeFeatures:
    """Local features of one keyframe for geometric verification.
    keypoints: (M, 2) float32 pixels; descriptors: (M, F) (uint8 binary or float32);
    points3d: (M, 3) float32 in the keyframe frame, NaN where unknown."""

    keypoints: np.ndarray
    descriptors: np.ndarray
    points3d: np.ndarray


@dataclass
class PlaceModelRef:
    """Which trained place-recognition model this map was built with: checkpoint path + its config."""

    checkpoint: str
    config: dict[str, Any] = field(default_factory=dict)


@dataclass
class MapData:
    """A stored map. poses: (N, 4, 4) T_map_keyframe; descriptors: (N, D) float32;
    thumbnails: (N, h, w) uint8 or None; image_paths: N paths or None."""

    ids: np.ndarray
    timestamps: np.ndarray
    poses: np.ndarray
    descriptors: np.ndarray
    thumbnails: np.ndarray | None = None
    image_paths: list[str] | None = None
    features: list[KeyframeFeatures] | None = None
    place_model: PlaceModelRef | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    cloud: PointCloudData | None = None

    def __post_init__(self):
        self.ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        n = len(self.ids)
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64)
        self.descriptors = np.asarray(self.descriptors, dtype=np.float32)
        checks = [
            (self.timestamps.shape == (n,), f"timestamps {self.timestamps.shape}, expected ({n},)"),
            (self.poses.shape == (n, 4, 4), f"poses {self.poses.shape}, expected ({n}, 4, 4)"),
            (self.descriptors.ndim == 2 and len(self.descriptors) == n, f"descriptors {self.descriptors.shape}, expected ({n}, D)"),
            (self.thumbnails is None or (np.ndim(self.thumbnails) == 3 and len(self.thumbnails) == n), "thumbnails must be (N, h, w)"),
            (self.image_paths is None or len(self.image_paths) == n, f"image_paths must have {n} entries"),
            (self.features is None or len(self.features) == n, f"features must have {n} entries"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(f"MapData: {msg}")
        if self.thumbnails is not None:
            self.thumbnails = np.asarray(self.thumbnails, dtype=np.uint8)

    def __len__(self) -> int:
        return len(self.ids)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_digests(folder: Path | str) -> dict[str, dict[str, Any]]:
    """name -> {bytes, sha256} of the files directly in ``folder`` (what map.json records)."""
    return {p.name: {"bytes": p.stat().st_size, "sha256": _sha256(p)}
            for p in sorted(Path(folder).iterdir()) if p.is_file()}


def save_map(path: Path | str, data: MapData) -> Path:
    """Write ``data`` as a map folder at ``path`` (replacing an existing one atomically)."""
    from backend.point_cloud import write_ply

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        arrays = dict(ids=data.ids, timestamps=data.timestamps, poses=data.poses, descriptors=data.descriptors)
        if data.thumbnails is not None:
            arrays["thumbnails"] = data.thumbnails
        np.savez(tmp / "map.npz", **arrays)
        if data.features is not None:
            feats = {}
            for k, f in enumerate(data.features):
                feats[f"k{k}_keypoints"] = np.asarray(f.keypoints, dtype=np.float32)
                feats[f"k{k}_descriptors"] = np.asarray(f.descriptors)
                feats[f"k{k}_points3d"] = np.asarray(f.points3d, dtype=np.float32)
            np.savez(tmp / "features.npz", **feats)
        if data.cloud is not None:
            write_ply(tmp / "cloud.ply", data.cloud)
        files = file_digests(tmp)
        meta = {
            "format_version": FORMAT_VERSION,
            "keyframes": len(data),
            "descriptor_dim": int(data.descriptors.shape[1]),
            "image_paths": data.image_paths,
            "place_model": None if data.place_model is None else {"checkpoint": data.place_model.checkpoint, "config": data.place_model.config},
            "metadata": data.metadata,
            "files": files,
        }
        (tmp / "map.json").write_text(json.dumps(meta, indent=2, default=_json_default))
        _swap_in(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    log.info("saved map with %d keyframes to %s", len(data), path)
    return path


def _json_default(o):
    if isinstance(o, (np.integer, np.floating)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"map metadata: {type(o).__name__} is not JSON serialisable")


def _swap_in(tmp: Path, path: Path) -> None:
    """Replace the folder ``path`` by ``tmp``: a directory cannot os.replace a non-empty one, so
    the old map is moved aside first and removed only once the new one is in place."""
    if path.exists() and not path.is_dir():
        raise MapFormatError(path, "exists and is not a map folder")
    old = None
    if path.exists():
        old = path.with_name(f".{path.name}.old-{os.getpid()}")
        os.replace(path, old)
    try:
        os.replace(tmp, path)
    except OSError:
        if old is not None:
            os.replace(old, path)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def load_map(path: Path | str, verify_checksums: bool = True, cloud: bool = True) -> MapData:
    """Read a map folder; raises MapFormatError for a missing, other-version, truncated or corrupt map.
    cloud False: the point cloud is not read (``MapData.cloud`` None; its file is still checked),
    for a reader that needs only poses and descriptors (reading it imports open3d, ~1.3 s)."""
    from backend.point_cloud import read_ply

    path = Path(path)
    meta_path = path / "map.json"
    if not meta_path.is_file():
        raise MapFormatError(path, "not a map folder (no map.json); expected map.json + map.npz [+ features.npz, cloud.ply]")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapFormatError(meta_path, f"corrupt or truncated JSON ({exc})") from exc
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if version != FORMAT_VERSION:
        raise MapFormatError(path, f"map format version {version!r}, this build reads version {FORMAT_VERSION}; re-create the map")
    for name, info in meta.get("files", {}).items():
        f = path / name
        if not f.is_file():
            raise MapFormatError(f, "listed in map.json but missing")
        size = f.stat().st_size
        if size != info["bytes"]:
            raise MapFormatError(f, f"truncated or modified: {size} bytes, map.json says {info['bytes']}")
        if verify_checksums and _sha256(f) != info["sha256"]:
            raise MapFormatError(f, "corrupt: sha256 does not match map.json")
    if "map.npz" not in meta.get("files", {}):
        raise MapFormatError(path, "map.json lists no map.npz")
    arrays = _load_npz(path / "map.npz")
    feats = None
    if (path / "features.npz").is_file():
        fz = _load_npz(path / "features.npz")
        feats = [
            KeyframeFeatures(fz[f"k{k}_keypoints"], fz[f"k{k}_descriptors"], fz[f"k{k}_points3d"]) for k in range(len(arrays["ids"]))
        ]
    pm = meta.get("place_model")
    try:
        data = MapData(
            ids=arrays["ids"],
            timestamps=arrays["timestamps"],
            poses=arrays["poses"],
            descriptors=arrays["descriptors"],
            thumbnails=arrays.get("thumbnails"),
            image_paths=meta.get("image_paths"),
            features=feats,
            place_model=None if pm is None else PlaceModelRef(pm["checkpoint"], pm.get("config", {})),
            metadata=meta.get("metadata", {}),
            cloud=read_ply(path / "cloud.ply") if cloud and (path / "cloud.ply").is_file() else None,
        )
    except (KeyError, ValueError) as exc:
        raise MapFormatError(path, f"inconsistent map contents: {exc}") from exc
    return data


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise MapFormatError(path, f"unreadable (truncated or corrupt npz: {exc})") from exc


class MapStore:
    """A map folder on disk: ``MapStore(path).save(data)``, ``.load()``, ``.exists()``."""

    def __init__(self, path: Path | str):
        self.path = Path(path)

    def exists(self) -> bool:
        return (self.path / "map.json").is_file()

    def save(self, data: MapData) -> Path:
        return save_map(self.path, data)

    def load(self, verify_checksums: bool = True) -> MapData:
        return load_map(self.path, verify_checksums)
