"""The baselines on the full Nordland set (summer reference, winter query, 3576 frames each).

Patch-normalised 64x32 thumbnails, AUC with recall over all queries, tolerance ds + 10 frames
(single frame: 11), beside the numbers the issue measured with the original public codes
(pySeqSLAM, oravus DeltaDescriptors). One JSON object per line with --json.

    python benchmarks/nordland_baselines.py --json [--data ../shared/data] [--frames N]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
# The issue's measurements with the original codes (AUC, recall over all queries).
ISSUE_AUC = {("seqslam", 2): 0.108, ("seqslam", 4): 0.357, ("seqslam", 10): 0.589, ("seqslam", 20): 0.718,
             ("delta", 2): 0.097, ("delta", 10): 0.053, ("single", 1): 0.032}


def nordland_descriptors(data: Path, frames: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2048) patch-normalised descriptors of summer and winter (first ``frames`` frames)."""
    import cv2

    from loop_closure.descriptors import create_descriptor

    pn = create_descriptor("patchnorm", width=64, height=32, patch=8)
    out = []
    for season in ("summer", "winter"):
        files = sorted((data / "nordland" / season).glob("images-*.png"))[:frames]
        if not files:
            raise FileNotFoundError(f"no Nordland frames in {data / 'nordland' / season}")
        out.append(np.stack([pn.compute(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)) for f in files]))
    return out[0], out[1]


def evaluate(method: str, ds: int, ref: np.ndarray, query: np.ndarray, **params) -> dict:
    from slam.evaluation.place import correct_by_frames, place_metrics, tolerance_frames
    from slam.vpr_run import build_recognizer

    rec = build_recognizer(method, ds, None, params)
    t0 = time.perf_counter()
    rec.fit(ref)
    top = rec.match_topk(query, k=10)
    seconds = time.perf_counter() - t0
    ds_eff = 1 if method == "single" else ds
    tol = tolerance_frames(ds_eff)
    m = place_metrics(correct_by_frames(top.idx, np.arange(len(query)), tol), top.confidence, tol)
    return {"method": method, "ds": ds_eff, "descriptor": "patchnorm", "positions": "none", "auc": round(m.auc, 4),
            "average_precision": round(m.average_precision, 4), "recall_at_1": round(m.recall_at_1, 4),
            "tolerance_frames": tol, "frames": m.frames, "seconds": round(seconds, 1), "params": params,
            "issue_auc": ISSUE_AUC.get((method, ds_eff))}


CONFIGS = [("single", 1, {}), ("delta", 2, {}), ("delta", 10, {}),
           ("seqslam", 2, {}), ("seqslam", 4, {}), ("seqslam", 10, {}), ("seqslam", 20, {})]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    ref, query = nordland_descriptors(a.data, a.frames)
    for method, ds, params in CONFIGS:
        r = evaluate(method, ds, ref, query, **params)
        print(json.dumps(r) if a.json else f"{method:8s} ds={r['ds']:2d} auc {r['auc']:.3f} (issue {r['issue_auc']}) "
              f"recall@1 {r['recall_at_1']:.3f} {r['seconds']:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
