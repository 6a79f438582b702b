"""Per-frame cost of DeepSeqSLAM's live ``query`` (what a localization session pays each frame).

A reference of ``--places`` frames with random ``--dim`` descriptors (timing does not depend on
content), the recognizer fitted with the embedded default's network (``--hidden`` 2048 units,
whitening 256, imprinted, 0 epochs), then a query traversal fed one ``QueryWindow`` per frame as
``slam.pipeline.localization`` does (the last ``ds`` frames; fewer at the session's start), with
``--threads`` torch threads (default 1: the session loop runs with one). Prints one JSON object:
``{"ms_per_query_median", "ms_per_query_mean", "frames", "places", "hidden", "ds", "dim", ...}``.
With ``--check`` the streamed results are compared against the whole-traversal ``match_topk``
(the exact batch computation) on the same windows.

    python benchmarks/deepseqslam_query.py                 # hidden 2048, ds 10, 560 places
    python benchmarks/deepseqslam_query.py --frames 60     # a quick one
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def run(places: int, frames: int, hidden: int, ds: int, dim: int, threads: int, seed: int, check: bool,
        search: str | None) -> dict:
    import numpy as np
    import torch

    torch.set_num_threads(threads)
    from loop_closure.base import QueryWindow
    from loop_closure.deepseqslam import DeepSeqSLAM

    rng = np.random.default_rng(seed)
    ref = rng.standard_normal((places, dim), dtype=np.float32)
    start = int(rng.integers(0, max(1, places - frames)))
    query = ref[start:start + frames] + 0.5 * rng.standard_normal((min(frames, places - start), dim), dtype=np.float32)
    kw = {} if search is None else {"search": search}
    rec = DeepSeqSLAM(ds=ds, hidden=hidden, epochs=0, whiten=256, integrator_init=0.1, **kw)
    t0 = time.perf_counter()
    rec.fit(ref)
    fit_s = time.perf_counter() - t0
    ms, best, conf = [], [], []
    for k in range(len(query)):
        window = QueryWindow(query[max(0, k - ds + 1):k + 1], None, k)
        t0 = time.perf_counter()
        m = rec.query(window)
        ms.append(1e3 * (time.perf_counter() - t0))
        best.append(m.ref_idx)
        conf.append(m.score)
    out = {"benchmark": "deepseqslam_query", "places": places, "frames": len(query), "hidden": hidden, "ds": ds,
           "dim": dim, "threads": threads, "ms_per_query_median": round(float(np.median(ms)), 2),
           "ms_per_query_mean": round(float(np.mean(ms)), 2), "ms_first_query": round(ms[0], 2),
           "fit_seconds": round(fit_s, 2),
           "top1_hit_rate": round(float(np.mean(np.array(best) == start + np.arange(len(query)))), 4)}
    if check:
        top = rec.match_topk(query, None, k=1)
        out["same_top1_as_match_topk"] = bool(np.array_equal(top.idx[:, 0], best))
        out["max_abs_confidence_diff"] = float(np.max(np.abs(top.confidence - np.array(conf))))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--places", type=int, default=560, help="reference places (the embedded default's route)")
    ap.add_argument("--frames", type=int, default=200, help="query frames fed one window at a time")
    ap.add_argument("--hidden", type=int, default=2048)
    ap.add_argument("--ds", type=int, default=10)
    ap.add_argument("--dim", type=int, default=256, help="descriptor size")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--search", choices=("exact", "faiss", "auto"), default=None,
                    help="place search (default: the recognizer's)")
    ap.add_argument("--check", action="store_true", help="compare with match_topk on the same windows")
    a = ap.parse_args(argv)
    print(json.dumps(run(a.places, a.frames, a.hidden, a.ds, a.dim, a.threads, a.seed, a.check, a.search)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
