"""`slam vpr`: place recognition of a query traversal against a reference, with metrics.

Steps: open both sequences, compute (or read cached) descriptors, build the position input,
fit the recognizer on the reference, match the query (top-k, streamed), decide correctness from
the ground truth, write ``metrics.json``, ``matches.csv`` (the top ``top_k`` per query),
``pr_curve.png``, ``score_matrix.png`` and the effective ``vpr_config.yaml``.

Ground truth (slam.vpr_truth): a ``ground_truth`` file (VPR-Bench .npy, tutorial .npz, csv
pairs); else frame-aligned datasets of equal length (``frame_aligned``, e.g. Nordland: true
reference index = query index); else positions (gt poses or GPS) in both (the query's nearest
reference position). With an index, a match is correct within ``tolerance`` frames of it
(default ds + 10, the paper's), or within ``max_distance_m`` metres. Without any truth (anyone's
image folders) the run writes the matches and the score matrix, and ``metrics.json`` says
``"ground_truth": "none"`` with no accuracy numbers.

``--positions odometry:map``: the method's score rows go through ``loop_closure.route_filter``
along the reference route (the reference's map positions), driven by the query's odometry step
distances; ``metrics.json`` then records the filter's settings under ``route_filter``.
"""

from __future__ import annotations

import csv
import io
import logging
import time
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime
from pathlib import Path
from typing import Any, Callable

import numpy as np

from slam.errors import ConfigError, DatasetError
from slam.fileio import default_cache_dir
from loop_closure.registry import recipe, recognizers
from slam.pipeline.recognition import default_augment, default_params

log = logging.getLogger(__name__)

METHODS = tuple(recognizers())  # loop_closure's registry: deepseqslam, seqslam, delta, diagonal, single
SCORE_MATRIX_MAX_CELLS = 25_000_000  # above this the PNG shows the matches only (no (M, N) matrix)


@dataclass
class VprOptions:
    """Everything a `slam vpr` run depends on (saved next to the results)."""

    reference: str
    query: str
    method: str = "seqslam"
    ds: int = 10
    descriptor: str = "patchnorm"
    descriptor_params: dict[str, Any] = field(default_factory=dict)
    positions: str = "none"
    params: dict[str, Any] = field(default_factory=dict)  # recognizer keywords
    output: str | None = None
    data_root: str | None = None
    cache_dir: str | None = None  # None: $SLAM_CACHE or ~/.cache/deepseqslam; "" disables the cache
    tolerance: int | None = None  # frames; None: ds + 10
    max_distance_m: float | None = None  # if set, correct = within this distance (needs positions)
    frames: int | None = None  # use only the first N frames of each traversal
    k: int = 10  # matches kept per query for recall@N (at least top_k)
    top_k: int = 5  # matches per query written to matches.csv
    ground_truth: str | None = None  # truth file (slam.evaluation.ground_truth); None: frames / positions
    plots: bool = True
    seed: int = 0
    augment: int | None = None  # DeepSeqSLAM: augmented reference copies; None: --param augment, else default_augment


@dataclass
class VprResult:
    """metrics: what metrics.json holds; output: the folder; idx: (M, k) top-k matches;
    confidence: (M,); gt_idx: (M,) true reference index (-1 unknown); correct: (M, k) bool, None
    without ground truth."""

    metrics: dict[str, Any]
    output: Path
    idx: np.ndarray
    confidence: np.ndarray
    gt_idx: np.ndarray
    correct: np.ndarray | None


# what a run writes into its folder (a rerun into the same --output replaces them all)
VPR_OUTPUTS = ("metrics.json", "matches.csv", "vpr_config.yaml", "pr_curve.png", "score_matrix.png")


def build_recognizer(method: str, ds: int, position_frame: str | None, params: dict[str, Any]):
    """A PlaceRecognizer by name (loop_closure's registry). ``position_frame``: how a recognizer
    with a position input (DeepSeqSLAM) uses positions."""
    from loop_closure.registry import create_recognizer, recognizer_info

    try:
        info = recognizer_info(method)
    except KeyError:
        raise ConfigError(f"unknown method {method!r}; choose from {', '.join(METHODS)}") from None
    try:
        extra = {"position_frame": position_frame} if info.positions else {}
        return create_recognizer(method, ds, **{**extra, **params})
    except ImportError as exc:
        raise ConfigError(f"--method {method}: {info.target} is not available ({exc})") from None


def _image(frame) -> np.ndarray:
    """The image place recognition looks at: the one rule of ``slam.pipeline.adapters``."""
    from slam.pipeline.adapters import place_image_name

    name = place_image_name(frame)
    if name is None:
        raise DatasetError(f"frame {frame.index} carries no image")
    return frame.images[name]


def reference_augmentation(dataset, descriptor: str, descriptor_params: dict[str, Any] | None, n: int,
                           copies: int, seed: int = 0) -> np.ndarray | None:
    """(copies, n, D) descriptors of photometrically augmented copies of the first n reference
    images, for ``DeepSeqSLAM.fit(..., augmented=...)``; None when copies is 0."""
    from loop_closure.deepseqslam.augment import augmented_descriptors
    from loop_closure.descriptors import create_descriptor

    if copies < 0:
        raise ConfigError(f"augment: number of augmented copies must be >= 0, got {copies}")
    if copies == 0:
        return None
    try:
        desc = create_descriptor(descriptor, **(descriptor_params or {}))
    except (ValueError, ImportError, FileNotFoundError) as exc:
        raise ConfigError(f"--descriptor {descriptor}: {exc}") from None
    return augmented_descriptors(desc, [_image(dataset[i]) for i in range(n)], copies, seed)


def _dataset_key(spec: str, root: str | None) -> str:
    from slam.datasets.registry import resolve_spec

    r = resolve_spec(spec, root)
    return f"{r.loader.name}:{r.path.resolve() if r.path is not None else spec}"


def traversal_descriptors(dataset, spec: str, opts: VprOptions, n: int, progress: Callable | None = None) -> np.ndarray:
    """(n, D) descriptors of the first n frames, through the on-disk cache."""
    from loop_closure.descriptors import compute_descriptors, create_descriptor

    try:
        desc = create_descriptor(opts.descriptor, **opts.descriptor_params)
    except (ValueError, ImportError, FileNotFoundError) as exc:
        raise ConfigError(f"--descriptor {opts.descriptor}: {exc}") from None
    cache = None if opts.cache_dir == "" else Path(opts.cache_dir) if opts.cache_dir else default_cache_dir() / "descriptors"
    return compute_descriptors(desc, lambda i: _image(dataset[i]), n, cache, _dataset_key(spec, opts.data_root),
                               progress=progress)


def _positions(mode: str, dataset, n: int, seed: int):
    from slam.positions import make_positions

    p = make_positions(mode, dataset, seed=seed)
    return p if p.positions is None else replace(p, positions=p.positions[:n])


def _route_filtered(rec, ref, n_ref: int, d_q: np.ndarray, q_odometry: np.ndarray, opts: "VprOptions"):
    """``odometry:map``: the recognizer's score rows through the route filter along the reference
    route (the map's positions of the reference frames) -> (TopKMatches, its metrics entry)."""
    from loop_closure.route_filter import RouteFilter, RouteFilterConfig, score_blocks, step_distances
    from slam.positions import dataset_xy

    try:
        route_xy = dataset_xy(ref)[:n_ref]
    except DatasetError as exc:
        raise DatasetError(f"--positions odometry:map needs the reference's map positions (gt poses or GPS): {exc}") from None
    cfg = RouteFilterConfig()
    rf = RouteFilter(route_xy, cfg)
    return rf.run(score_blocks(rec, d_q, q_odometry), step_distances(q_odometry), k=max(opts.k, opts.top_k)), {
        **asdict(cfg), "route_length_m": round(float(rf.s[-1]), 1),
        "input": "query odometry step distances along the reference route; reference map positions"}


def run_vpr(opts: VprOptions, progress: Callable[[str, int, int], None] | None = None) -> VprResult:
    """Run one place-recognition experiment; see the module docstring. progress(stage, done, total)."""
    from slam.datasets.registry import open_sequence
    from slam.evaluation.place import place_metrics, tolerance_frames
    from slam.fileio import atomic_write_json, atomic_write_text
    from slam.vpr_truth import select_truth

    if opts.method not in METHODS:
        raise ConfigError(f"unknown method {opts.method!r}; choose from {', '.join(METHODS)}")
    if opts.ds < 1:
        raise ConfigError(f"--ds must be >= 1, got {opts.ds}")
    if opts.top_k < 1:
        raise ConfigError(f"--top-k must be >= 1, got {opts.top_k}")
    ref = open_sequence(opts.reference, opts.data_root)
    query = open_sequence(opts.query, opts.data_root)
    n_ref = len(ref) if opts.frames is None else min(len(ref), opts.frames)
    n_q = len(query) if opts.frames is None else min(len(query), opts.frames)
    if n_ref < 2 or n_q < 1:
        raise DatasetError(f"too few frames: reference {n_ref}, query {n_q}")
    from loop_closure.registry import recognizer_info

    ds = opts.ds if recognizer_info(opts.method).sequence else 1
    if opts.tolerance is not None and opts.tolerance < 0:
        raise ConfigError(f"--tolerance: expected a number of frames >= 0, got {opts.tolerance}")
    if opts.max_distance_m is not None and not opts.max_distance_m > 0:
        raise ConfigError(f"--max-distance: expected metres > 0, got {opts.max_distance_m}")
    tol = tolerance_frames(ds) if opts.tolerance is None else int(opts.tolerance)
    truth = select_truth(ref, query, n_ref, n_q, opts.ground_truth, opts.tolerance, opts.max_distance_m)

    def prog(stage):
        return None if progress is None else (lambda done, total: progress(stage, done, total))

    d_ref = traversal_descriptors(ref, opts.reference, opts, n_ref, prog("reference descriptors"))
    d_q = traversal_descriptors(query, opts.query, opts, n_q, prog("query descriptors"))
    p_ref = _positions(opts.positions, ref, n_ref, opts.seed)
    p_q = _positions(opts.positions, query, n_q, opts.seed + 1)
    params = {**default_params(opts.method, opts.descriptor), **opts.params}
    fit_kw: dict[str, Any] = {}
    info = recognizer_info(opts.method)
    if info.augmented:
        copies = opts.augment if opts.augment is not None else int(params.pop("augment", default_augment(opts.descriptor)))
        params.pop("augment", None)
        fit_kw["augmented"] = reference_augmentation(ref, opts.descriptor, opts.descriptor_params, n_ref, copies, opts.seed)
    try:
        rec = build_recognizer(opts.method, ds, p_ref.frame, params)
    except TypeError as exc:
        raise ConfigError(f"--param for {opts.method}: {exc}") from None
    if p_ref.positions is not None and not info.positions:
        log.info("%s ignores the position input (%s)", opts.method, p_ref.label)
    t0 = time.perf_counter()
    rec.fit(d_ref, p_ref.positions, **fit_kw)
    train_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    route = None
    if p_q.route:
        top, route = _route_filtered(rec, ref, n_ref, d_q, p_q.positions, opts)
    else:
        top = rec.match_topk(d_q, p_q.positions, k=max(opts.k, opts.top_k))
    match_s = time.perf_counter() - t0
    correct = truth.correct(top.idx, tol, opts.max_distance_m)
    metrics: dict[str, Any] = {}
    m = None
    if correct is not None:
        m = place_metrics(correct, top.confidence, tol, has_truth=truth.has_truth(opts.max_distance_m))
        metrics.update(m.to_json())
        metrics.update({"auc_convention": "recall = correct accepted / queries with a true reference",
                        "average_precision_convention": "sklearn average_precision_score over top-1 matches"})
        if truth.table is not None:  # the file decided, not a frame tolerance
            metrics.update(tolerance_frames=None, queries_without_truth=truth.table.queries_without_truth())
        elif opts.max_distance_m is not None:  # metres decided, not frames
            metrics.update(tolerance_frames=None, tolerance_m=float(opts.max_distance_m))
    else:
        metrics.update(frames=n_q, ground_truth_note=truth.note)
    metrics.update({
        "match_seconds": match_s, "train_seconds": train_s, "method": opts.method, "ds": ds,
        "descriptor": opts.descriptor, "positions": p_ref.label, "reference": opts.reference, "query": opts.query,
        "reference_frames": n_ref, "ground_truth": truth.label, "top_k": min(opts.top_k, top.idx.shape[1]),
        "max_distance_m": opts.max_distance_m,
        "augmented_copies": 0 if fit_kw.get("augmented") is None else len(fit_kw["augmented"]),
        "recipe": {"descriptor": opts.descriptor, "descriptor_params": dict(opts.descriptor_params or {}),
                   "descriptor_dim": int(d_ref.shape[1]), "recognizer": recipe(rec),
                   "augmented_copies": 0 if fit_kw.get("augmented") is None else len(fit_kw["augmented"])},
    })
    if route is not None:
        metrics["route_filter"] = route
    from slam.pipeline.outputs import clear_previous_run, safe_name  # the one folder-name rule of sessions, maps and runs

    out = Path(opts.output) if opts.output else Path("results") / safe_name(opts.query) / (
        f"vpr-{opts.method}-ds{ds}-{datetime.now():%Y%m%d-%H%M%S}")
    out.mkdir(parents=True, exist_ok=True)
    clear_previous_run(out, VPR_OUTPUTS)
    atomic_write_json(out / "metrics.json", metrics)
    atomic_write_text(out / "matches.csv", matches_csv(top, correct, opts.top_k))
    import yaml

    atomic_write_text(out / "vpr_config.yaml", yaml.safe_dump(asdict(opts), sort_keys=False))
    if opts.plots:
        from slam.evaluation.place import pr_curve
        from slam.evaluation.place_plots import plot_pr_curve, plot_score_matrix

        title = f"{opts.method} ds={ds} {opts.descriptor} positions={p_ref.label}"
        if m is not None:
            plot_pr_curve(out / "pr_curve.png", pr_curve(top.confidence, correct[:, 0]), f"{title}: AUC {m.auc:.3f}")
        scores = None
        if n_q * n_ref <= SCORE_MATRIX_MAX_CELLS:
            scores = rec.match(d_q, p_q.positions)
        plot_score_matrix(out / "score_matrix.png", scores, top.idx[:, 0], None if correct is None else correct[:, 0],
                          truth.gt_idx, n_ref, title)
    if m is not None:
        log.info("vpr %s: auc %.3f recall@1 %.3f -> %s", opts.method, m.auc, m.recall_at_1, out)
    else:
        log.info("vpr %s: no ground truth, matches only -> %s", opts.method, out)
    return VprResult(metrics, out, top.idx, top.confidence, truth.gt_idx, correct)


def matches_csv(top, correct: np.ndarray | None, top_k: int) -> str:
    """top: TopKMatches (M, k); correct: (M, k) bool or None -> csv text, one group of top_k rows
    per query (rank 1 = best). score: the method's score; confidence: the query's top-1 confidence
    (the PR curve's threshold, on rank 1 only); correct: 1 / 0, empty without ground truth."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["query", "rank", "reference", "score", "confidence", "correct"])
    k = min(top_k, top.idx.shape[1])
    for i in range(top.idx.shape[0]):
        for r in range(k):
            conf = f"{float(top.confidence[i]):.6g}" if r == 0 else ""
            ok = "" if correct is None else int(bool(correct[i, r]))
            w.writerow([i, r + 1, int(top.idx[i, r]), f"{float(top.scores[i, r]):.6g}", conf, ok])
    return buf.getvalue()

