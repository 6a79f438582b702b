"""The baselines on the full Nordland set (summer reference, winter query, 3576 frames each).

AUC with recall over all queries, tolerance ds + 10 frames (single frame: 11), beside the
numbers the issue measured with the original public codes (pySeqSLAM, oravus DeltaDescriptors).
Two descriptors of the 64 x 32 frames:

- ``openseqslam``: pySeqSLAM's own preprocessing (the descriptor ``openseqslam``, also
  ``slam vpr --descriptor openseqslam``: rounded patch z-scores, flat patches -127 as its uint8
  NaN cast leaves them). With the default (faithful) SeqSLAM / Delta these rows are the
  reproduction of the issue's numbers.
- ``patchnorm``: this project's float patch normalisation (flat patches 0), what ``slam vpr``
  uses by default; the same algorithms do better on it.

Rows with ``variant: "online"`` are SeqSLAM searching causally (the ds frames ending at the query,
velocities vmin..vmax step vskip: what ``query`` does in a live session). One JSON object per line
with --json; about 6 minutes on 2 shared cores.

    python benchmarks/nordland_baselines.py --json [--data ../shared/data] [--frames N] [--methods seqslam,delta]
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
DESCRIPTORS = ("openseqslam", "patchnorm")
# Non-default algorithm variants: name -> recognizer parameters.
VARIANTS = {"default": {}, "online": {"window": "causal", "velocities": "vskip"}}


def nordland_descriptors(data: Path, frames: int | None = None, kind: str = "patchnorm") -> tuple[np.ndarray, np.ndarray]:
    """(N, 2048) descriptors of summer and winter (first ``frames`` frames); kind: see DESCRIPTORS."""
    import cv2

    from loop_closure.descriptors import create_descriptor

    if kind not in DESCRIPTORS:
        raise ValueError(f"unknown descriptor {kind!r}; choose from {', '.join(DESCRIPTORS)}")
    desc = create_descriptor(kind, width=64, height=32, patch=8)
    out = []
    for season in ("summer", "winter"):
        files = sorted((data / "nordland" / season).glob("images-*.png"))[:frames]
        if not files:
            raise FileNotFoundError(f"no Nordland frames in {data / 'nordland' / season}")
        # RGB as the Nordland loader gives them (pySeqSLAM greys the RGB PNGs itself, float weights).
        out.append(desc.compute_batch([cv2.imread(str(f), cv2.IMREAD_COLOR)[..., ::-1] for f in files]))
    return out[0], out[1]


def evaluate(method: str, ds: int, ref: np.ndarray, query: np.ndarray, descriptor: str = "patchnorm",
             variant: str = "default", **params) -> dict:
    from slam.evaluation.place import correct_by_frames, place_metrics, tolerance_frames
    from slam.vpr_run import build_recognizer

    params = {**VARIANTS[variant], **params}
    rec = build_recognizer(method, ds, None, params)
    t0 = time.perf_counter()
    rec.fit(ref)
    top = rec.match_topk(query, k=10)
    seconds = time.perf_counter() - t0
    ds_eff = 1 if method == "single" else ds
    tol = tolerance_frames(ds_eff)
    m = place_metrics(correct_by_frames(top.idx, np.arange(len(query)), tol), top.confidence, tol)
    return {"method": method, "ds": ds_eff, "descriptor": descriptor, "variant": variant, "positions": "none",
            "auc": round(m.auc, 4), "average_precision": round(m.average_precision, 4),
            "recall_at_1": round(m.recall_at_1, 4), "tolerance_frames": tol, "frames": m.frames,
            "seconds": round(seconds, 1), "params": params, "issue_auc": ISSUE_AUC.get((method, ds_eff)),
            "reproduces_issue": descriptor == "openseqslam" and variant == "default"}


# (method, ds, descriptor, variant)
CONFIGS = (
    [("single", 1, d, "default") for d in DESCRIPTORS]
    + [("delta", ds, d, "default") for d in DESCRIPTORS for ds in (2, 10)]
    + [("seqslam", ds, d, "default") for d in DESCRIPTORS for ds in (2, 4, 10, 20)]
    + [("seqslam", ds, "patchnorm", "online") for ds in (2, 4, 10, 20)]
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--methods", default="single,delta,seqslam", help="comma-separated subset")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    methods = set(a.methods.split(","))
    descs = {d: nordland_descriptors(a.data, a.frames, d) for d in DESCRIPTORS}
    for method, ds, desc, variant in CONFIGS:
        if method not in methods:
            continue
        r = evaluate(method, ds, *descs[desc], descriptor=desc, variant=variant)
        print(json.dumps(r) if a.json else f"{method:8s} ds={r['ds']:2d} {desc:11s} {variant:7s} auc {r['auc']:.3f} "
              f"(issue {r['issue_auc']}) recall@1 {r['recall_at_1']:.3f} {r['seconds']:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
