"""One pass over a traversal's frames: odometry, global descriptor and thumbnail of each frame.

Loading a frame is the expensive part on generated (rendered) and large real data, so the mapping
session reads each reference frame once for all three products.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.datasets.base import Dataset
from slam.pipeline.adapters import place_image, thumbnail
from slam.pipeline.odometry import OdometryChain, OnlineOdometry
from slam.pipeline.prefetch import Prefetch
from slam.pipeline.stages import ProgressFn

log = logging.getLogger(__name__)



@dataclass
class FramePass:
    chain: OdometryChain
    descriptors: np.ndarray  # (N, D) float32
    thumbnails: np.ndarray  # (N, h, w) uint8
    cloud: np.ndarray  # (N, CLOUD_POINTS, 3) body-frame points of every CLOUD_EVERY-th frame (NaN: none)


CHUNK = 100
CLOUD_EVERY = 10  # frames between the clouds kept for the map's point cloud
CLOUD_POINTS = 300  # points kept per such frame


def sparse_points(frame, rig, rng: np.random.Generator) -> np.ndarray:
    """(CLOUD_POINTS, 3) points in the body frame (NaN rows pad): the frame's own cloud, else its
    depth image back-projected; all NaN when it has neither."""
    out = np.full((CLOUD_POINTS, 3), np.nan)
    P = None
    if frame.points is not None and len(frame.points):
        P = np.asarray(frame.points, dtype=np.float64)
    elif rig is not None and "depth" in frame.images:
        raw = np.asarray(frame.images["depth"])
        d = raw.astype(np.float64)
        if raw.dtype.kind != "f":  # integer depth (e.g. 16-bit millimetres): the rig's scale
            d = d / rig.depth_scale
        v, u = np.nonzero((d > 0) & np.isfinite(d) & (d < 60.0))
        if len(u):
            z = d[v, u]
            K = rig.left.K
            P = np.c_[(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z]
    if P is None or not len(P):
        return out
    pick = rng.choice(len(P), size=min(CLOUD_POINTS, len(P)), replace=False)
    out[: len(pick)] = P[pick]
    if rig is not None:
        out = out @ rig.T_body_left[:3, :3].T + rig.T_body_left[:3, 3]
    return out


def _pass_chunk(dataset: Dataset, odo: OnlineOdometry, descriptor, a: int, b: int, progress, stage, n,
                prefetch: int) -> dict:
    rel = np.tile(np.eye(4), (b - a, 1, 1))
    info = np.zeros((b - a, 6, 6))
    ok = np.ones(b - a, bool)
    desc, thumbs = [], []
    cloud = np.full((b - a, CLOUD_POINTS, 3), np.nan)
    rng = np.random.default_rng(a)
    with Prefetch(dataset, b, prefetch, start=a) as ahead:
        for k, frame in zip(range(a, b), ahead):
            s = odo.step(frame)
            if k > 0:
                rel[k - a], ok[k - a] = s.T_prev_curr, bool(s.ok)
                info[k - a] = s.information if s.ok else 0.0
            img = place_image(frame)
            desc.append(descriptor.compute(img))
            thumbs.append(thumbnail(img))
            if k % CLOUD_EVERY == 0:
                cloud[k - a] = sparse_points(frame, dataset.rig, rng)
            if progress is not None:
                progress(stage, k + 1, n)
    return {"rel": rel, "information": info, "ok": ok, "descriptors": np.stack(desc).astype(np.float32),
            "thumbnails": np.stack(thumbs), "cloud": cloud}


def run_frame_pass(dataset: Dataset, source: str, params: dict, descriptor, chunk_dir: Path | None = None,
                   progress: ProgressFn | None = None, stage: str = "frames", frames: int | None = None,
                   prefetch: int = 4) -> FramePass:
    """Odometry + descriptors + thumbnails of the first ``frames`` frames (default all), with
    ``prefetch`` frames read ahead in a thread (``session.prefetch_frames``; 0: none).

    With ``chunk_dir`` the pass is saved in chunks of CHUNK frames and an interrupted pass resumes
    at the first missing chunk: a fresh odometry source is primed on the frame before it, so the
    step into the chunk is measured as usual (the tracker's keyframe restarts there, so the steps
    just after the resume point differ slightly from an uninterrupted pass). A fresh source for
    every chunk would make resumed and uninterrupted passes identical, but a source's state is
    more than a few frames: on Nordland a GPS gap across a chunk start turned "resumed after a gap"
    (a failed step) into a fresh "first fix", and the session fell apart (> 24 tracking losses)."""
    from slam.fileio import NPZ_READ_ERRORS, atomic_path

    n = len(dataset) if frames is None else min(frames, len(dataset))
    parts: list[dict] = []
    odo: OnlineOdometry | None = None
    for a in range(0, n, CHUNK):
        b = min(n, a + CHUNK)
        path = None if chunk_dir is None else Path(chunk_dir) / f"chunk_{a:08d}.npz"
        if path is not None and path.exists():
            try:
                with np.load(path) as z:
                    parts.append({k: z[k] for k in z.files})
                odo = None  # the next computed chunk needs a primed source
                if progress is not None:
                    progress(stage, b, n)
                continue
            except NPZ_READ_ERRORS:  # a truncated chunk
                log.warning("%s unreadable: recomputing", path)
        if odo is None:
            odo = OnlineOdometry(dataset, source, params, n)
            if a > 0:
                odo.step(dataset[a - 1])  # prime the tracker; its own step is not used
        part = _pass_chunk(dataset, odo, descriptor, a, b, progress, stage, n, prefetch)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    np.savez(f, **part)
        parts.append(part)
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    cat["rel"][0], cat["information"][0], cat["ok"][0] = np.eye(4), 0.0, True
    ts = np.asarray(dataset.timestamps[:n], dtype=np.float64)
    failed = int((~cat["ok"]).sum())
    if failed:
        log.info("%s: %d of %d odometry steps failed", dataset.name, failed, n - 1)
    chain = OdometryChain(ts, cat["rel"], cat["information"], cat["ok"])
    return FramePass(chain, cat["descriptors"], cat["thumbnails"], cat["cloud"])
