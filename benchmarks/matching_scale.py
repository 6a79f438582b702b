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

FAISS paths (``loop_closure.search``; ``deepseqslam-faiss``, ``single-faiss``): the same fit, then
``match_topk`` through the FAISS index (``index_build_seconds`` apart), and the exact search of
the same recognizer in the same process on ``--exact-sample`` query frames (0: all), whose top-1
it agrees with (``top1_agreement``) and whose time gives ``exact_ratio`` (exact / FAISS seconds,
extrapolated to all frames when sampled: ``exact_seconds_estimated``). Above ``MAX_FIT_FRAMES``
(e.g. ``--frames 1000000``) only these run, on the search alone: single-frame retrieval over
``--frames`` random unit descriptors, DeepSeqSLAM's last layer as a synthetic imprinted-like
head (unit rows x 30 in 512 dims, N(0, 0.1^2) bias: a trained head's scale) with query states at
cosine 0.92 to their place's row (what 35,768 random-descriptor windows measure);
``ms_per_query`` for a batch of the sampled queries and ``ms_per_live_query`` one at a time.

    python benchmarks/matching_scale.py --json                 # the full run (heavy: minutes)
    python benchmarks/matching_scale.py --json --frames 4000   # a quick one
    python benchmarks/matching_scale.py --json --frames 1000000 --dim 256   # FAISS at 1M places
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import time

METHODS = ("seqslam", "delta", "diagonal", "single", "deepseqslam", "single-faiss", "deepseqslam-faiss")
FAISS_METHODS = ("single-faiss", "deepseqslam-faiss")
FULL_ROUTE_FRAMES = 35_768
MAX_FIT_FRAMES = 100_000  # above: the search alone (a fit would hold 2 x frames x dim floats and run minutes)
LIVE_QUERIES = 200  # one-at-a-time queries timed for ms_per_live_query


def _limit_threads(n: int) -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        os.environ[var] = str(n)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def run_one(method: str, frames: int, dim: int, ds: int, threads: int, seed: int, seqslam_metric: str,
            block_rows: int, pca: int | None, hidden: int = 512) -> dict:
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

        params = {"epochs": 0, "hidden": hidden}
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
    # input projection once per frame; the recurrence a GEMM, or (an imprinted shift) a gather of
    # h units per window step (``model.recurrent_addmm``)
    gather = rec._inference().lstm().hh_gather is not None
    lstm = 2.0 * frames * (k * 4 * h + (ds - 1) * h * (1 if gather else 4 * h))
    a, b = torch.randn(1024, h), torch.randn(h, n)
    a @ b
    t0 = time.perf_counter()
    for _ in range(3):
        a @ b
    rate = 3 * 2.0 * 1024 * h * n / (time.perf_counter() - t0)
    return {"recurrence": "gather" if gather else "gemm", "gflop": round((head + lstm) / 1e9, 1), "gflop_head": round(head / 1e9, 1),
            "gemm_gflops_measured": round(rate / 1e9, 1), "seconds_at_gemm_rate": round((head + lstm) / rate, 2)}


def run_faiss(method: str, frames: int, dim: int, ds: int, threads: int, seed: int, pca: int | None,
              exact_sample: int, tail_sample: int | None = None, hidden: int = 512) -> dict:
    """A FAISS path, its index build and its exact reference in this process -> the JSON record."""
    import numpy as np

    if frames > MAX_FIT_FRAMES:
        return _faiss_search_only(method, frames, dim, threads, seed, exact_sample or 1000, tail_sample)
    rng = np.random.default_rng(seed)
    ref = rng.standard_normal((frames, dim), dtype=np.float32)
    query = ref + 0.5 * rng.standard_normal((frames, dim), dtype=np.float32)
    if method == "deepseqslam-faiss":
        import torch

        torch.set_num_threads(threads)
        from loop_closure.deepseqslam import DeepSeqSLAM

        params = {"epochs": 0, "hidden": hidden, "search": "faiss"}
        if tail_sample is not None:
            params["search_params"] = {"tail_sample": tail_sample}
        rec = DeepSeqSLAM(ds=ds, **params)
        build = lambda: rec._inference().head_index(rec._search_config())  # noqa: E731
        exact = lambda ends: rec._topk(query, None, 1, ends)  # noqa: E731
    else:
        from loop_closure.single import SingleFrame

        params = {"pca": pca, "search": "faiss"}
        rec = SingleFrame(**params)
        build = rec.place_index
        exact = lambda ends: collect_exact(rec, query, ends)  # noqa: E731
    t0 = time.perf_counter()
    rec.fit(ref, None)
    train_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    index = build()
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    top = rec.match_topk(query, None, k=1)
    seconds = time.perf_counter() - t0 + build_s  # what a first match costs, the build included
    ends = np.arange(frames) if not exact_sample or exact_sample >= frames else \
        np.sort(rng.choice(frames, exact_sample, replace=False))
    if method == "deepseqslam-faiss":
        rec.settings.search = "exact"
    else:
        rec.search = dataclasses.replace(rec.search, mode="exact")
    t0 = time.perf_counter()
    ex = exact(ends)
    exact_s = time.perf_counter() - t0
    est = exact_s * frames / len(ends)
    out = {"method": method, "frames": frames, "seconds": round(seconds, 2), "index_build_seconds": round(build_s, 2),
           "ms_per_query": round(1e3 * (seconds - build_s) / frames, 4), "peak_rss_mb": round(_peak_rss_mb(), 1),
           "train_seconds": round(train_s, 2), "dim": dim, "ds": 1 if method == "single-faiss" else ds,
           "threads": threads, "params": params, "index": index.describe(), "nlist": index.nlist, "nprobe": index.nprobe,
           "index_mb": round(index.nbytes / 2**20, 1), "exact_sample": len(ends),
           "top1_agreement": round(float(np.mean(top.idx[ends, 0] == ex.idx[:, 0])), 4),
           "top1_hit_rate": round(float(np.mean(top.idx[:, 0] == np.arange(frames))), 4),
           "exact_seconds_sample": round(exact_s, 2), "exact_seconds_estimated": round(est, 2),
           "exact_ratio": round(est / seconds, 2)}
    if method == "deepseqslam-faiss":
        out["tail_sample"] = rec._search_config().tail_sample
        budget = _flop_budget(rec, frames, ds)
        lstm = budget["gflop"] - budget["gflop_head"]
        out.update({"gflop_lstm": round(lstm, 1), "gemm_gflops_measured": budget["gemm_gflops_measured"],
                    "lstm_seconds_at_gemm_rate": round(lstm / budget["gemm_gflops_measured"], 2)})
    return out


def collect_exact(rec, query, ends):
    return rec.match_topk(query[ends], None, k=1)


def _faiss_search_only(method: str, frames: int, dim: int, threads: int, seed: int, sample: int,
                       tail_sample: int | None = None) -> dict:
    """--frames above MAX_FIT_FRAMES: the place search alone over ``frames`` places (module doc)."""
    import numpy as np

    from loop_closure.search import SearchConfig, exact_topk

    rng = np.random.default_rng(seed)
    cfg = SearchConfig(mode="faiss", **({} if tail_sample is None else {"tail_sample": tail_sample}))
    s = np.sort(rng.choice(frames, sample, replace=False))
    t0 = time.perf_counter()
    if method == "single-faiss":
        from loop_closure.matching import l2_normalize
        from loop_closure.single import SingleFrame

        rec = SingleFrame(search=cfg)
        rec.fit(rng.standard_normal((frames, dim), dtype=np.float32))
        q = rec._ref[s] + 0.5 / np.sqrt(dim) * rng.standard_normal((sample, dim), dtype=np.float32)
        search = lambda x: rec.match_topk(x, None, k=1).idx  # noqa: E731
        build = rec.place_index
        weights, bias, q = rec._ref, None, l2_normalize(q)
        params = {"search": "faiss", "dim": dim}
    else:
        import torch

        torch.set_num_threads(threads)
        from loop_closure.deepseqslam.inference import InferenceCache, head_search
        from loop_closure.deepseqslam.model import DeepSeqNet, ModelConfig

        dim = hidden = 512
        net = DeepSeqNet(ModelConfig(64, 0, hidden, frames)).eval()
        w = rng.standard_normal((frames, hidden), dtype=np.float32)
        w *= 30.0 / np.linalg.norm(w, axis=1, keepdims=True)  # imprinted rows: unit x imprint_scale
        with torch.no_grad():
            net.head.weight.copy_(torch.from_numpy(w))
            net.head.bias.copy_(torch.from_numpy(0.1 * rng.standard_normal(frames, dtype=np.float32)))
        del w
        noise = rng.standard_normal((sample, hidden), dtype=np.float32)
        noise /= np.linalg.norm(noise, axis=1, keepdims=True)
        weights, bias = net.head.weight.detach().numpy(), net.head.bias.detach().numpy()
        q = 0.92 * weights[s] / 30.0 + np.sqrt(1 - 0.92 ** 2) * noise  # cosine 0.92 to the own row
        cache = InferenceCache(net)
        search = lambda x: head_search(net, torch.from_numpy(x), 1, None, cfg, cache)[0]  # noqa: E731
        build = lambda: cache.head_index(cfg)  # noqa: E731
        params = {"search": "faiss", "hidden": hidden, "bias": "N(0, 0.1^2)", "tail_sample": cfg.tail_sample}
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    index = build()
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    got = search(q)
    batch_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(min(LIVE_QUERIES, sample)):
        search(q[i:i + 1])
    live_s = (time.perf_counter() - t0) / min(LIVE_QUERIES, sample)
    t0 = time.perf_counter()
    want, _ = exact_topk(weights, bias, q, 1)
    exact_s = time.perf_counter() - t0
    return {"method": method, "frames": frames, "queries": sample, "dim": dim, "threads": threads, "params": params,
            "setup_seconds": round(setup_s, 2), "index_build_seconds": round(build_s, 2),
            "ms_per_query": round(1e3 * batch_s / sample, 3), "ms_per_live_query": round(1e3 * live_s, 3),
            "exact_ms_per_query": round(1e3 * exact_s / sample, 3), "exact_ratio": round(exact_s / batch_s, 2),
            "top1_agreement": round(float(np.mean(got[:, 0] == want[:, 0])), 4),
            "top1_hit_rate": round(float(np.mean(got[:, 0] == s)), 4), "index": index.describe(), "nlist": index.nlist, "nprobe": index.nprobe,
            "index_mb": round(index.nbytes / 2**20, 1), "peak_rss_mb": round(_peak_rss_mb(), 1),
            "seconds": round(batch_s, 2)}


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
    ap.add_argument("--exact-sample", type=int, default=None,
                    help=f"FAISS methods: exact search on this many query frames (0: all; default all up to "
                         f"{FULL_ROUTE_FRAMES} frames, else 1000)")
    ap.add_argument("--tail-sample", type=int, default=None,
                    help="deepseqslam-faiss: places sampled for the softmax's tail (default: the library's; 0: off)")
    ap.add_argument("--hidden", type=int, default=None,
                    help="DeepSeqSLAM's units (default: the library's recipe, slam.pipeline.recognition.METHOD_PARAMS; "
                         "512: the paper's); the search-only run above 100,000 places keeps its 512-d head")
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.hidden is None:
        sys.path.insert(0, str(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
        from slam.pipeline.recognition import METHOD_PARAMS

        a.hidden = int(METHOD_PARAMS["deepseqslam"]["hidden"])
    if a.child:
        _limit_threads(a.threads)
        if a.child in FAISS_METHODS:
            rec = run_faiss(a.child, a.frames, a.dim, a.ds, a.threads, a.seed, a.pca or None, a.exact_sample,
                            a.tail_sample, a.hidden)
        else:
            rec = run_one(a.child, a.frames, a.dim, a.ds, a.threads, a.seed, a.seqslam_metric, a.block_rows,
                          a.pca or None, a.hidden)
        print(json.dumps(rec), flush=True)
        return 0
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        ap.error(f"unknown methods {bad}; choose from {METHODS}")
    if a.frames > MAX_FIT_FRAMES:
        methods = [m for m in methods if m in FAISS_METHODS]
    if a.exact_sample is None:
        a.exact_sample = 0 if a.frames <= FULL_ROUTE_FRAMES else 1000
    if any(m.startswith("deepseqslam") for m in methods):
        try:
            import loop_closure.deepseqslam  # noqa: F401
        except ImportError as exc:
            print(f"skipping deepseqslam: {exc}", file=sys.stderr)
            methods = [m for m in methods if not m.startswith("deepseqslam")]
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        env[var] = str(a.threads)
    status = 0
    for m in methods:
        cmd = [sys.executable, __file__, "--child", m, "--frames", str(a.frames), "--dim", str(a.dim), "--ds", str(a.ds),
               "--threads", str(a.threads), "--seed", str(a.seed), "--block-rows", str(a.block_rows),
               "--seqslam-metric", a.seqslam_metric, "--pca", str(a.pca), "--exact-sample", str(a.exact_sample),
               "--hidden", str(a.hidden)]
        if a.tail_sample is not None:
            cmd += ["--tail-sample", str(a.tail_sample)]
        # A fresh process per method: its peak RSS is that method's alone.
        p = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if p.returncode != 0:
            print(f"{m} failed (exit {p.returncode}):\n{p.stderr[-2000:]}", file=sys.stderr)
            status = 1
            continue
        rec = json.loads(p.stdout.strip().splitlines()[-1])
        if a.json:
            print(json.dumps(rec), flush=True)
        elif "top1_agreement" in rec:
            print(f"{rec['method']:18s} {rec['frames']:7d} places  {rec['seconds']:8.2f} s "
                  f"({rec['ms_per_query']:.3f} ms/query)  agreement {rec['top1_agreement']:.4f}  "
                  f"exact x{rec['exact_ratio']}  peak {rec['peak_rss_mb']:8.0f} MB", flush=True)
        else:
            print(f"{rec['method']:12s} {rec['frames']:6d} frames  match {rec['seconds']:8.1f} s  "
                  f"peak {rec['peak_rss_mb']:8.0f} MB  (fit {rec['train_seconds']:.1f} s)", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
