"""Speed and retrieval difficulty of the synthetic town.

Prints ONE JSON object: frames_per_second (full frames: stereo + depth + LiDAR + GPS, one core,
from CPU time so other load on the machine does not skew it), frames_per_second_wall, width,
height, frames (default traversal length), and recall_at_1 = {night, snow, rain}: single-frame
recall@1 of each condition's left images against every synthetic-day frame, with patch-normalised
64x48 thumbnails (SeqSLAM-style, 8x8 patches, sum of absolute differences); a match is correct
when the retrieved day frame is within 5 m of the query's ground-truth position.

    python benchmarks/synthetic_render.py [--stride 2] [--timing-frames 30] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

THUMB = (64, 48)
PATCH = 8
TOLERANCE_M = 5.0


def thumbnail(img: np.ndarray) -> np.ndarray:
    """Patch-normalised thumbnail, flattened (THUMB[0] * THUMB[1],) float32."""
    import cv2

    t = cv2.resize(img, THUMB, interpolation=cv2.INTER_AREA).astype(np.float32)
    h, w = t.shape
    p = t.reshape(h // PATCH, PATCH, w // PATCH, PATCH).transpose(0, 2, 1, 3).reshape(-1, PATCH * PATCH)
    p = (p - p.mean(axis=1, keepdims=True)) / (p.std(axis=1, keepdims=True) + 1e-3)
    return p.ravel()


def recall_at_1(ref_desc, ref_pos, q_desc, q_pos, tol=TOLERANCE_M) -> float:
    d = np.abs(q_desc[:, None, :] - ref_desc[None, :, :]).sum(-1)  # (Q, R) SAD
    best = np.argmin(d, axis=1)
    gd = np.linalg.norm(q_pos[:, None, :2] - ref_pos[None, :, :2], axis=2)
    has_match = gd.min(axis=1) < tol
    correct = gd[np.arange(len(q_desc)), best] < tol
    return float(correct[has_match].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stride", type=int, default=2, help="use every N-th query frame (default 2)")
    ap.add_argument("--timing-frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="(the output is always one JSON line)")
    args = ap.parse_args()
    import cv2

    cv2.setNumThreads(1)  # one core
    from slam.datasets.synthetic import SyntheticDataset

    day = SyntheticDataset("day", seed=args.seed)
    day[0]  # warm-up
    n = min(args.timing_frames, len(day) - 1)
    c0, w0 = time.process_time(), time.perf_counter()
    for i in range(1, n + 1):
        day[i]
    cpu, wall = (time.process_time() - c0) / n, (time.perf_counter() - w0) / n
    ref = np.stack([thumbnail(day.image(i)) for i in range(len(day))])
    recall = {}
    for c in ("night", "snow", "rain"):
        q = SyntheticDataset(c, seed=args.seed, lidar=False)
        idx = np.arange(0, len(q), args.stride)
        qd = np.stack([thumbnail(q.image(int(i))) for i in idx])
        recall[c] = round(recall_at_1(ref, day.gt.positions, qd, q.gt.positions[idx]), 3)
    print(json.dumps({
        "frames_per_second": round(1.0 / cpu, 2),
        "frames_per_second_wall": round(1.0 / wall, 2),
        "ms_per_frame_cpu": round(cpu * 1000, 1),
        "width": day.width,
        "height": day.height,
        "frames": len(day),
        "recall_at_1": recall,
        "query_stride": args.stride,
        "tolerance_m": TOLERANCE_M,
    }))


if __name__ == "__main__":
    main()
