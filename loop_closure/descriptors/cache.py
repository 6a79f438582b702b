"""Descriptors of a traversal, cached on disk in resumable chunks.

Layout: ``ROOT/<dataset>/<descriptor>-<hash>/`` with ``meta.json`` (what the hash covers),
``chunk_<start>.npy`` while computing and ``descriptors.npy`` once complete. The hash covers
the dataset key (name or path), its frame count and the descriptor's ``config`` (every
parameter that changes the output), so changing a parameter never reuses stale descriptors.
Every file is written to a temporary name and renamed, so an interrupted run leaves only whole
chunks and the next run computes just the missing ones.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

log = logging.getLogger(__name__)

DEFAULT_CHUNK = 512


def cache_key(dataset_key: str, frames: int, config: dict[str, Any]) -> str:
    """Hex digest identifying (dataset, frame count, descriptor config)."""
    blob = json.dumps({"dataset": dataset_key, "frames": int(frames), "descriptor": config}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", s).strip("_")[:80] or "x"


def _atomic_save(path: Path, array: np.ndarray) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".npy")
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, array)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def cache_dir_for(root: Path | str, dataset_key: str, frames: int, descriptor) -> Path:
    """Folder of one (dataset, descriptor config) pair under ``root``."""
    key = cache_key(dataset_key, frames, descriptor.config)
    return Path(root) / _slug(dataset_key) / f"{_slug(descriptor.name)}-{key[:16]}"


def compute_descriptors(
    descriptor,
    load_image: Callable[[int], np.ndarray],
    frames: int,
    cache_root: Path | str | None = None,
    dataset_key: str = "",
    chunk: int = DEFAULT_CHUNK,
    progress: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """Descriptors (frames, dim) float32 of images ``load_image(0 .. frames-1)``.

    descriptor: has ``name``, ``config`` and ``compute_batch(list of images) -> (n, dim)``;
    cache_root None: no cache; dataset_key: the traversal's name or path (part of the key);
    progress(done, total) is called after each chunk.
    """
    if frames <= 0:
        raise ValueError("no frames to describe")
    if cache_root is None:
        out = []
        for a in range(0, frames, chunk):
            out.append(np.asarray(descriptor.compute_batch([load_image(i) for i in range(a, min(frames, a + chunk))]), np.float32))
            if progress:
                progress(min(frames, a + chunk), frames)
        return np.concatenate(out)
    if not dataset_key:
        raise ValueError("a descriptor cache needs a dataset key (the traversal's name or path)")
    folder = cache_dir_for(cache_root, dataset_key, frames, descriptor)
    final = folder / "descriptors.npy"
    if final.exists():
        try:
            x = np.load(final)
        except (ValueError, OSError, EOFError) as exc:  # truncated or corrupt: it is only a cache
            log.warning("%s is unreadable (%s): recomputing", final, exc)
            x = None
        if x is not None and x.ndim == 2 and x.shape[0] == frames:
            log.info("descriptors from cache %s", final)
            return x
        if x is not None:
            log.warning("%s holds shape %s, expected (%d, D): recomputing", final, x.shape, frames)
    folder.mkdir(parents=True, exist_ok=True)
    meta = {"dataset": dataset_key, "frames": frames, "descriptor": descriptor.config, "chunk": chunk}
    meta_path = folder / "meta.json"
    try:
        old_chunk = json.loads(meta_path.read_text()).get("chunk") if meta_path.exists() else chunk
    except (ValueError, OSError):
        old_chunk = None  # unreadable meta: its chunks cannot be trusted
    if old_chunk != chunk:
        for old in folder.glob("chunk_*.npy"):  # chunks of another size cannot be stitched
            old.unlink()
    tmp = meta_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(meta, indent=1, sort_keys=True, default=str))
    os.replace(tmp, meta_path)
    parts = []
    for a in range(0, frames, chunk):
        b = min(frames, a + chunk)
        path = folder / f"chunk_{a:08d}.npy"
        part = None
        if path.exists():
            try:
                part = np.load(path)
            except (ValueError, OSError, EOFError):
                part = None
            if part is not None and part.shape[0] != b - a:
                part = None
        if part is None:
            part = np.asarray(descriptor.compute_batch([load_image(i) for i in range(a, b)]), np.float32)
            _atomic_save(path, part)
        parts.append(part)
        if progress:
            progress(b, frames)
    x = np.concatenate(parts)
    _atomic_save(final, x)
    for a in range(0, frames, chunk):
        (folder / f"chunk_{a:08d}.npy").unlink(missing_ok=True)
    return x
