"""Matching time of each place recognizer at the scale of the full Nordland route.

A reference and a query of ``--frames`` frames (default 35,768, the full route at 1 fps) with
random descriptors (timing does not depend on content); each method runs ``fit`` then
``match_topk`` (streamed in blocks of query rows, so no (M, N) float64 matrix ever exists) in its
own process, limited to ``--threads`` BLAS/torch threads (default 2), and reports the matching
time and the process's peak resident memory. One JSON object per line with ``--json``:
``{"method", "frames", "seconds", "peak_rss_mb", "train_seconds", "dim", "ds", "params"}``.

DeepSeqSLAM is timed when ``loop_closure.deepseqslam`` imports: an untrained network
(epochs = 0; training time is not matching time) does a forward pass over every query window
with the top-1 taken per block. SeqSLAM is timed with ``metric=euclidean`` (one BLAS product per
block; on patch-normalised descriptors it ranks like OpenSeqSLAM's mean absolute difference,
which costs ~6x more here); pass ``--seqslam-metric sad --pca 0`` to time that instead. The
baselines project the descriptors onto 512 principal axes of the reference (``--pca``, the
PCA is fitted in ``fit``, not timed as matching; DeepSeqSLAM whitens its own input, to 64 dims at
ds=10 with its default ``whiten="auto"``).

    python benchmarks/matching_scale.py --json                 # the full run (heavy: minutes)
    python benchmarks/matching_scale.py --json --frames 4000   # a quick one
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

METHODS = ("seqslam", "delta", "diagonal", "single", "deepseqslam")
FULL_ROUTE_FRAMES = 35_768


def _limit_threads(n: int) -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        os.environ[var] = str(n)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def run_one(method: str, frames: int, dim: int, ds: int, threads: int, seed: int, seqslam_metric: str,
            block_rows: int, pca: int | None) -> dict:
    """Fit + match_topk of one method in this process -> the JSON record."""
    import numpy as np

    rng = np.random.default_rng(seed)
    ref = rng.standard_normal((frames, dim), dtype=np.float32)
    # The query revisits the reference with noise, so the matches are not all ties.
    query = ref + 0.5 * rng.standard_normal((frames, dim), dtype=np.float32)
    params: dict = {}
    if method == "seqslam":
        from loop_closure.seqslam import SeqSLAM

        params = {"metric": seqslam_metric, "block_rows": block_rows, "pca": pca}
        rec = SeqSLAM(ds=ds, **params)
    elif method == "delta":
        from loop_closure.delta import DeltaDescriptors

        params = {"block_rows": block_rows, "pca": pca}
        rec = DeltaDescriptors(ds=ds, **params)
    elif method == "diagonal":
        from loop_closure.diagonal import DiagonalMatch

        params = {"block_rows": block_rows, "pca": pca}
        rec = DiagonalMatch(ds=ds, **params)
    elif method == "single":
        from loop_closure.single import SingleFrame

        params = {"block_rows": block_rows, "pca": pca}
        rec = SingleFrame(**params)
    elif method == "deepseqslam":
        import torch

        torch.set_num_threads(threads)
        from loop_closure.deepseqslam import DeepSeqSLAM

        params = {"epochs": 0, "hidden": 512}
        rec = DeepSeqSLAM(ds=ds, **params)
    else:
        raise ValueError(f"unknown method {method!r}")
    t0 = time.perf_counter()
    rec.fit(ref, None)
    train_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    top = rec.match_topk(query, None, k=1)
    seconds = time.perf_counter() - t0
    hit = float(np.mean(top.idx[:, 0] == np.arange(frames)))
    rec_out = {"method": method, "frames": frames, "seconds": round(seconds, 2), "peak_rss_mb": round(_peak_rss_mb(), 1),
               "train_seconds": round(train_s, 2), "dim": dim, "ds": 1 if method == "single" else ds,
               "threads": threads, "params": params, "top1_hit_rate": round(hit, 4)}
    if method == "deepseqslam":
        rec_out.update(_flop_budget(rec, frames, ds))
        rec_out.update(_versus_nn_lstm(rec, query))
    return rec_out


def _versus_nn_lstm(rec, query, rows: int = 2048) -> dict:
    """Same-run baseline: the plain forward (``nn.LSTM`` over each window, ``nn.Linear``, softmax,
    top-1) against ``match_topk``'s path on the same first ``rows`` query windows."""
    import numpy as np
    import torch

    from loop_closure.deepseqslam.train import build_inputs
    from loop_closure.deepseqslam.windows import window_indices

    sub = query[:rows]
    feats = rec._features(sub)[None]
    t0 = time.perf_counter()
    with torch.no_grad():
        for a in range(0, len(sub), rec.block_rows):
            x = build_inputs(feats, window_indices(len(sub), rec.ds, np.arange(a, min(len(sub), a + rec.block_rows))))
            torch.softmax(rec.net(torch.from_numpy(x)), dim=1).max(dim=1)
    plain = time.perf_counter() - t0
    t0 = time.perf_counter()
    rec.match_topk(sub, None, k=1)
    fast = time.perf_counter() - t0
    return {"nn_lstm_seconds_first_rows": round(plain, 2), "seconds_first_rows": round(fast, 2),
            "rows_compared": len(sub), "speedup_vs_nn_lstm": round(plain / fast, 2)}


def _flop_budget(rec, frames: int, ds: int) -> dict:
    """DeepSeqSLAM's matching is dense linear algebra: its multiply-add count and the GEMM rate this
    process gets on a classifier-shaped product measured right after matching (the machine is
    shared, so the rate is measured, not assumed): what an ideal implementation would take here."""
    import torch

    h, n, k = rec.net.cfg.hidden, rec.places, rec.net.cfg.descriptor_dim
    head = 2.0 * frames * n * h
    lstm = 2.0 * frames * (k * 4 * h + (ds - 1) * h * 4 * h)  # input projection once per frame
    a, b = torch.randn(1024, h), torch.randn(h, n)
    a @ b
    t0 = time.perf_counter()
    for _ in range(3):
        a @ b
    rate = 3 * 2.0 * 1024 * h * n / (time.perf_counter() - t0)
    return {"gflop": round((head + lstm) / 1e9, 1), "gflop_head": round(head / 1e9, 1),
            "gemm_gflops_measured": round(rate / 1e9, 1), "seconds_at_gemm_rate": round((head + lstm) / rate, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=FULL_ROUTE_FRAMES, help="reference = query frames")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset of " + ",".join(METHODS))
    ap.add_argument("--dim", type=int, default=2048, help="descriptor size (patch-normalised 64x32 = 2048)")
    ap.add_argument("--ds", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--block-rows", type=int, default=512)
    ap.add_argument("--pca", type=int, default=512,
                    help="baselines project descriptors onto this many principal axes (0: off); DeepSeqSLAM whitens its own input")
    ap.add_argument("--seqslam-metric", default="euclidean", choices=("euclidean", "sad", "cosine"))
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        _limit_threads(a.threads)
        rec = run_one(a.child, a.frames, a.dim, a.ds, a.threads, a.seed, a.seqslam_metric, a.block_rows, a.pca or None)
        print(json.dumps(rec), flush=True)
        return 0
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        ap.error(f"unknown methods {bad}; choose from {METHODS}")
    if "deepseqslam" in methods:
        try:
            import loop_closure.deepseqslam  # noqa: F401
        except ImportError as exc:
            print(f"skipping deepseqslam: {exc}", file=sys.stderr)
            methods.remove("deepseqslam")
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        env[var] = str(a.threads)
    status = 0
    for m in methods:
        cmd = [sys.executable, __file__, "--child", m, "--frames", str(a.frames), "--dim", str(a.dim), "--ds", str(a.ds),
               "--threads", str(a.threads), "--seed", str(a.seed), "--block-rows", str(a.block_rows),
               "--seqslam-metric", a.seqslam_metric, "--pca", str(a.pca)]
        # A fresh process per method: its peak RSS is that method's alone.
        p = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if p.returncode != 0:
            print(f"{m} failed (exit {p.returncode}):\n{p.stderr[-2000:]}", file=sys.stderr)
            status = 1
            continue
        rec = json.loads(p.stdout.strip().splitlines()[-1])
        if a.json:
            print(json.dumps(rec), flush=True)
        else:
            print(f"{rec['method']:12s} {rec['frames']:6d} frames  match {rec['seconds']:8.1f} s  "
                  f"peak {rec['peak_rss_mb']:8.0f} MB  (fit {rec['train_seconds']:.1f} s)", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
