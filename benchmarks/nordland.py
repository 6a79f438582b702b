"""The DeepSeqSLAM paper's Nordland experiment: summer reference, winter query, 3576 frames.

    python benchmarks/nordland.py --json                       # the full grid (heavy on 2 cores)
    python benchmarks/nordland.py --json --methods deepseqslam --ds 2 --positions none,odometry

One JSON object per line: method, ds, descriptor, positions, auc (recall over all queries),
average_precision (sklearn over top-1 matches), recall_at_1, train_seconds, match_seconds, frames,
tunnels. A match is correct within +-(ds + 10) frames (the paper's tolerance). Baselines
(SeqSLAM, Delta, the diagonal match, single-frame) ignore positions and report positions "none". The full route is
evaluated (tunnels and station stops included, as in the paper); ``--tunnels exclude`` also drops
the dark (tunnel) query frames from the evaluation. Positions: ``gt`` is the per-frame GPS track
(one frame is ~240 m of track, so it names the place by itself), ``gps:SIGMA`` adds noise,
``odometry`` is simulated drifting wheel odometry used only relative to each window,
``odometry:map`` the same odometry plus the map frame once relocalized: the method's score rows go
through ``loop_closure.route_filter`` (an HMM along the reference route driven by the odometry's
step distances), for the baselines too; ``none``. The filter integrates every earlier frame, so an
``odometry:map`` row measures recognizer + tracking, not a ds-frame sequence alone.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from loop_closure.registry import recognizers  # noqa: E402 (after the path)

DATA = REPO / ".." / "shared" / "data"
ONNX = "onnx:" + str((DATA / "models" / "mobilenet_v1_imagenet_embedding.onnx").resolve())
METHODS = tuple(recognizers())  # loop_closure's registry: deepseqslam, seqslam, delta, diagonal, single
DARK = 20.0  # mean grey level below which a frame is a tunnel frame

# The DeepSeqSLAM training recipe (see the module docstring of loop_closure.deepseqslam.recognizer
# and the ablation in the report); augment = augmented copies of the reference images.
RECIPE = {"hidden": 512, "batch_size": 256, "lr": 2e-3, "whiten": "auto"}
# Cross-entropy epochs: the recognizer's default, 0 in every position mode (imprinted head; for
# gt / gps the LSTM's cell inputs also start as soft position steps across the route, see
# ``position_gain``). Measured on 1200 frames, gt, ds 2: 4 epochs after the imprint lowered AUC
# 0.92 -> 0.89. --epochs overrides.


def _image(frame) -> np.ndarray:
    return frame.images["rgb"]


def descriptors(spec: str, dataset, n: int, cache: Path | None) -> np.ndarray:
    from loop_closure.descriptors import compute_descriptors, create_descriptor

    d = create_descriptor(spec)
    return compute_descriptors(d, lambda i: _image(dataset[i]), n, cache, f"nordland:{dataset.path.resolve()}")


def evaluate(top, ds: int, keep: np.ndarray) -> dict:
    from slam.evaluation.place import correct_by_frames, place_metrics, tolerance_frames

    tol = tolerance_frames(ds)
    correct = correct_by_frames(top.idx, np.arange(len(top.idx)), tol)
    m = place_metrics(correct[keep], top.confidence[keep], tol)
    return {"auc": round(m.auc, 4), "average_precision": round(m.average_precision, 4),
            "recall_at_1": round(m.recall_at_1, 4), "recall_at_5": None if m.recall_at_5 is None else round(m.recall_at_5, 4),
            "tolerance_frames": tol}


def run(args) -> list[dict]:
    from slam.datasets.registry import open_sequence
    from dataclasses import astuple

    from slam.positions import OdometryNoise, dataset_xy, make_positions
    from slam.pipeline.recognition import default_augment, default_params
    from slam.vpr_run import build_recognizer, reference_augmentation

    root = Path(args.data)
    ref, qry = open_sequence("nordland-summer", root), open_sequence("nordland-winter", root)
    n = min(len(ref), len(qry)) if args.frames is None else args.frames
    cache = None if args.no_cache else Path(args.cache)
    keep = np.ones(n, bool)
    tunnels = "included (full route, as in the paper)"
    if args.tunnels == "exclude":
        import cv2

        grey = np.array([cv2.imread(str(p), cv2.IMREAD_GRAYSCALE).mean() for p in qry.files[:n]])
        keep = grey >= DARK
        tunnels = f"excluded from evaluation ({int((~keep).sum())} dark query frames)"
    ref_xy = dataset_xy(ref)  # the map's positions of the reference frames (the route filter's route)
    f = args.odometry_noise
    noise = OdometryNoise(*(f * v for v in astuple(OdometryNoise())))
    rows = []
    for spec in args.descriptors:
        kind = spec.partition(":")[0]
        t0 = time.perf_counter()
        dr, dq = descriptors(spec, ref, n, cache), descriptors(spec, qry, n, cache)
        desc_s = time.perf_counter() - t0
        aug = None
        for ds in args.ds:
            for method in args.methods:
                # baselines use no positions, but odometry:map runs them through the same route filter
                modes = args.positions if method == "deepseqslam" else \
                    ["none"] + [m for m in args.positions if m == "odometry:map"]
                for mode, search in ((m, s) for m in modes for s in (args.search if method == "deepseqslam" else [None])):
                    pr = make_positions(mode, ref, seed=1, odometry_noise=noise)
                    pq = make_positions(mode, qry, seed=2, odometry_noise=noise)  # another traversal: other noise
                    params = {}
                    if method == "deepseqslam":
                        # the descriptor's defaults first, as slam vpr and generalization.py
                        # (MobileNet: projected, not whitened)
                        params = {**default_params(method, spec), **RECIPE, "seed": args.seed}
                        if args.epochs is not None:
                            params["epochs"] = args.epochs
                        params["search"] = search
                        if args.search_params:
                            params["search_params"] = json.loads(args.search_params)
                    rec = build_recognizer(method, ds, pr.frame, params)
                    fit_kw = {}
                    if method == "deepseqslam":
                        copies = default_augment(spec) if args.augment is None else args.augment
                        if aug is None and copies > 0:
                            aug = reference_augmentation(ref, spec, None, n, copies, args.seed)
                        fit_kw = {"augmented": aug if copies > 0 else None}
                    t = time.perf_counter()
                    rpos = None if pr.positions is None or method != "deepseqslam" else pr.positions[:n]
                    rec.fit(dr, rpos, **fit_kw)
                    train_s = time.perf_counter() - t
                    t = time.perf_counter()
                    qpos = None if pq.positions is None else pq.positions[:n]
                    route_s = None
                    if pq.route:
                        top, route_s = route_filtered(rec, dq, qpos if method == "deepseqslam" else None, ref_xy[:n], qpos)
                    else:
                        top = rec.match_topk(dq, qpos if method == "deepseqslam" else None, k=10)
                    match_s = time.perf_counter() - t
                    row = {"method": method, "ds": ds, "descriptor": kind, "positions": pr.label,
                           **evaluate(top, ds, keep), "train_seconds": round(train_s, 1),
                           "match_seconds": round(match_s, 2), "descriptor_seconds": round(desc_s, 1),
                           "frames": int(keep.sum()), "tunnels": tunnels}
                    if search is not None:
                        row["search"] = search  # the last layer's place search (loop_closure.search)
                    if method == "deepseqslam":
                        row["train_accuracy"] = round(rec.train_result.train_accuracy, 4)
                        row["augmented_copies"] = 0 if fit_kw["augmented"] is None else len(fit_kw["augmented"])
                        st = rec.settings
                        row["recipe"] = {**params, "epochs": st.epochs, "whiten": st.whiten, "imprint": st.imprint,
                                         "integrator_init": st.integrator_init, "position_frame": pr.frame,
                                         "position_scale": st.position_scale, "position_gain": st.position_gain}
                    if method == "deepseqslam" and pr.frame == "relative":
                        row["motion_sigma_m"] = rec.settings.motion_sigma_m
                    if pr.frame == "relative":
                        row["odometry_noise_factor"] = args.odometry_noise
                    if route_s is not None:
                        row["route_filter_seconds"] = round(route_s, 2)
                    rows.append(row)
                    print(json.dumps(row) if args.json else _line(row), flush=True)
                    if method == "deepseqslam" and pr.frame == "relative" and not pr.route and rec.settings.motion_sigma_m:
                        # What the odometry's window shape does alone (no image): the baseline
                        # that shows what vision adds to the fused row above.
                        shape = odometry_only(pr.positions[:n], pq.positions[:n], ds, rec.settings.motion_sigma_m)
                        orow = {"method": "odometry-only", "ds": ds, "descriptor": "none", "positions": "odometry",
                                **evaluate(shape, ds, keep), "frames": int(keep.sum()),
                                "motion_sigma_m": rec.settings.motion_sigma_m, "odometry_noise_factor": args.odometry_noise}
                        rows.append(orow)
                        print(json.dumps(orow) if args.json else _line(orow), flush=True)
    return rows


def route_filtered(rec, dq: np.ndarray, qpos: np.ndarray | None, ref_xy: np.ndarray, odometry: np.ndarray):
    """``odometry:map``: the recognizer's score rows through ``loop_closure.route_filter`` with the
    query odometry's step distances -> (TopKMatches, seconds spent in the filter itself)."""
    from loop_closure.route_filter import RouteFilter, score_blocks, step_distances

    rf = RouteFilter(ref_xy)
    blocks = list(score_blocks(rec, dq, qpos))  # qpos: the recognizer's own position input (None for baselines)
    t = time.perf_counter()
    top = rf.run(blocks, step_distances(odometry), k=10)
    return top, time.perf_counter() - t


def odometry_only(ref_xy: np.ndarray, qry_xy: np.ndarray, ds: int, sigma):
    """Top-10 places by DeepSeqSLAM's motion term alone (softmax of ``recognizer.motion_logits``)."""
    import torch

    from loop_closure.deepseqslam.recognizer import motion_logits
    from loop_closure.deepseqslam.windows import window_shapes
    from loop_closure.matching import TopKMatches, topk_rows

    a, b = torch.from_numpy(window_shapes(ref_xy, ds)), torch.from_numpy(window_shapes(qry_xy, ds))
    p = torch.softmax(motion_logits(b, a, (a * a).sum(dim=1), ds, sigma), dim=1).numpy()
    idx, sc = topk_rows(p, 10)
    return TopKMatches(idx, sc, sc[:, 0].astype(np.float64))


def _line(r: dict) -> str:
    return (f"{r['method']:12s} ds={r['ds']:<3d} {r['descriptor']:9s} pos={r['positions']:9s} auc={r['auc']:.3f} "
            f"ap={r['average_precision']:.3f} r@1={r['recall_at_1']:.3f} train={r.get('train_seconds')}s match={r.get('match_seconds')}s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    ap.add_argument("--data", default=str(DATA), help="data root holding nordland/ (default ../shared/data)")
    ap.add_argument("--methods", default=",".join(METHODS), type=lambda s: s.split(","))
    ap.add_argument("--ds", default="2,10", type=lambda s: [int(v) for v in s.split(",")])
    ap.add_argument("--descriptors", default=f"patchnorm,{ONNX}", type=lambda s: s.split(","),
                    help="descriptor specs, comma-separated (default patchnorm and the MobileNet ONNX model)")
    ap.add_argument("--positions", default="gt,gps:20,odometry,odometry:map,none", type=lambda s: s.split(","),
                    help="DeepSeqSLAM position modes")
    ap.add_argument("--frames", type=int, default=None, help="only the first N frames")
    ap.add_argument("--epochs", type=int, default=None, help="DeepSeqSLAM cross-entropy epochs after the imprinted start (default 0 in every position mode)")
    ap.add_argument("--augment", type=int, default=None, help="augmented reference copies (default 8 patchnorm, 0 onnx)")
    ap.add_argument("--search", default="auto", type=lambda s: s.split(","),
                    help="DeepSeqSLAM place search, comma-separated rows: exact | faiss | auto (FAISS vs the exact reference)")
    ap.add_argument("--search-params", default=None, help='loop_closure.search.SearchConfig fields as JSON, e.g. \'{"candidates": 64}\'')
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--odometry-noise", type=float, default=1.0,
                    help="multiply every simulated wheel-odometry noise term (slam.positions.OdometryNoise) by this")
    ap.add_argument("--tunnels", choices=("include", "exclude"), default="include")
    from slam.fileio import default_cache_dir

    ap.add_argument("--cache", default=str(default_cache_dir() / "descriptors"),
                    help="descriptor cache ($SLAM_CACHE/descriptors, else ~/.cache/deepseqslam/descriptors)")
    ap.add_argument("--no-cache", action="store_true")
    args = ap.parse_args(argv)
    bad = [m for m in args.methods if m not in METHODS]
    if bad:
        ap.error(f"unknown methods {bad}; choose from {METHODS}")
    if not (Path(args.data) / "nordland" / "summer").is_dir():
        print(f"nordland data not found under {args.data}/nordland", file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(1)  # shared cores: one thread is faster than two fighting (measured)
    run(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
