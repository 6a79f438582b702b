"""One place-recognition recipe on data it was not tuned on: every method, two descriptors, ds 3/5/10.

    python benchmarks/generalization.py --json            # the full grid (16 min cold on 2 cores)
    python benchmarks/generalization.py --json --quick    # a subset for development (~4 min)
    python benchmarks/generalization.py --json --jobs 1   # in one process (22 min cold)

Pairs (reference -> query): Nordland summer -> winter (3576 frames); the generated town's day map
against its night, snow and rain, towns of seeds 0, 1, 2 (left camera at 256x192, every frame);
7-Scenes RedKitchen first half (frames 000000-000498) -> second half (000500-000998). Methods:
single, diagonal, seqslam, delta, deepseqslam, as ``slam vpr`` builds them
(``slam.vpr_run.build_recognizer``; DeepSeqSLAM with its default recipe and ``slam vpr``'s default
augmented copies, positions none). Descriptors: patchnorm and the MobileNet ONNX model, computed
once per traversal through the descriptor cache.

Correct (``slam.evaluation.place``): Nordland is frame-aligned, a match is correct within ds + 10
frames (the paper's). The town and 7-Scenes are not: a match is correct when the two camera poses
are within the same tolerance in metres, (ds + 10) x the reference's median frame spacing, and
their viewing directions within half the camera's horizontal field of view (so they share at least
half of it). Queries that have no correct reference at all (the second 7-Scenes half sees parts of
the kitchen the first does not) are left out of that row; ``queries_evaluated`` counts the rest.
Single-frame matches are evaluated at each row's tolerance, so the three methods of a row are
judged alike. ``tuned_on``: whether the defaults (or the project's tuning) were developed while
looking at this data. ``auc``: area under the PR curve, recall over all evaluated queries.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

DATA = REPO / ".." / "shared" / "data"
ONNX = "onnx:" + str((DATA / "models" / "mobilenet_v1_imagenet_embedding.onnx").resolve())
METHODS = ("single", "diagonal", "seqslam", "delta", "deepseqslam")
DS = (3, 5, 10)
TOWN_SEEDS = (0, 1, 2)
TOWN_CONDITIONS = ("night", "snow", "rain")
TOWN_SIZE = (256, 192)  # the synthetic preset's render size; descriptors shrink it further
SEVEN_SCENES_SPLIT = 250  # frame 000500 is the 250th of the every-2nd-frame folder
EXTRA_FRAMES = 10  # the paper's tolerance: ds + 10 frames


@dataclass
class Traversal:
    """One side of a pair. key: the descriptor cache's dataset key; image(i): the frame the
    descriptor sees; poses: (N, 4, 4) T_world_cam or None (frame-aligned data needs none);
    half_fov_deg: half the horizontal field of view (the viewing-direction tolerance)."""

    key: str
    n: int
    image: Callable[[int], np.ndarray]
    poses: np.ndarray | None = None
    half_fov_deg: float | None = None


@dataclass
class Pair:
    """name: row label; dataset: nordland | town | 7scenes; tuned_on / tuned_note: whether the
    defaults were developed while looking at this pair, and how."""

    name: str
    dataset: str
    reference: Traversal
    query: Traversal
    tuned_on: bool
    tuned_note: str
    seed: int | None = None


def _half_fov(K: np.ndarray, width: int) -> float:
    return float(np.degrees(np.arctan2(max(K[0, 2], width - 1 - K[0, 2]), K[0, 0])))


def nordland_pair(root: Path, frames: int | None) -> Pair:
    from slam.datasets.registry import open_sequence

    ref, qry = open_sequence("nordland-summer", root), open_sequence("nordland-winter", root)
    n = min(len(ref), len(qry)) if frames is None else frames
    # the same cache key as benchmarks/nordland.py: its descriptors are reused
    side = lambda d: Traversal(f"nordland:{d.path.resolve()}", n, lambda i: d[i].images["rgb"])  # noqa: E731
    return Pair("nordland summer->winter", "nordland", side(ref), side(qry), True,
                "the DeepSeqSLAM recipe (hidden, whitening, imprinting, copies) was measured on this pair")


def town_pair(seed: int, condition: str, frames: int | None) -> Pair:
    from slam.datasets.registry import open_sequence

    w, h = TOWN_SIZE

    def side(cond: str) -> Traversal:
        opts = {"seed": seed, "width": w, "height": h, "lidar": False, **({"frames": frames} if frames else {})}
        d = open_sequence(f"synthetic-{cond}", None, **opts)
        # only the left image: a dataset frame also renders the right camera
        return Traversal(f"synthetic:{cond}:seed{seed}:{w}x{h}:left", len(d), lambda i: d.image(i, "left"),
                         d.gt.poses, _half_fov(d.rig.left.K, w))

    tuned = seed == 0
    return Pair(f"town seed {seed} day->{condition}", "town", side("day"), side(condition), tuned,
                "the default session (seed 0) was tuned on this town" if tuned else "a town nothing was tuned on", seed)


def seven_scenes_pair(root: Path) -> Pair:
    from slam.datasets.registry import open_sequence

    d = open_sequence(f"7scenes:{(root / '7scenes-redkitchen').resolve()}")
    if d.gt is None or len(d.gt) != len(d):
        raise SystemExit("7scenes-redkitchen: every frame needs a pose for the metric tolerance")

    def side(a: int, b: int) -> Traversal:
        return Traversal(f"7scenes:{d.root.resolve()}:{a}-{b}", b - a, lambda i: d[a + i].images["rgb"],
                         d.gt.poses[a:b], _half_fov(d.rig.left.K, d.rig.left.width))

    return Pair("7scenes redkitchen first->second half", "7scenes", side(0, SEVEN_SCENES_SPLIT),
                side(SEVEN_SCENES_SPLIT, len(d)), True,
                "the session's 7-Scenes mechanisms were developed on this split, and DeepSeqSLAM's indoor "
                "loss was diagnosed on it (issue 13)")


def pose_truth(ref: Traversal, qry: Traversal, ds: int):
    """(M, N) bool truth of a non-frame-aligned pair: camera centres within (ds + 10) x the
    reference's median frame spacing, viewing directions within half the field of view."""
    from slam.evaluation.ground_truth import PlaceTruth
    from slam.pipeline.scale import place_spacing

    tol_m = (ds + EXTRA_FRAMES) * place_spacing(ref.poses)
    pr, pq = ref.poses[:, :3, 3], qry.poses[:, :3, 3]
    dist = np.linalg.norm(pq[:, None, :] - pr[None, :, :], axis=2)
    cos = np.clip(qry.poses[:, :3, 2] @ ref.poses[:, :3, 2].T, -1.0, 1.0)
    hard = (dist <= tol_m) & (cos >= np.cos(np.radians(ref.half_fov_deg)))
    truth = PlaceTruth(hard, hard, Path("poses"), "pose tolerance")
    return truth, {"metres": round(float(tol_m), 4), "degrees": round(ref.half_fov_deg, 2)}


def evaluate(top, ds: int, truth=None) -> dict:
    """Metrics of TopKMatches ``top`` (M, k): frame-aligned (truth None) or a PlaceTruth."""
    from slam.evaluation.place import correct_by_frames, place_metrics, tolerance_frames

    tol = tolerance_frames(ds, EXTRA_FRAMES)
    if truth is None:
        correct, keep = correct_by_frames(top.idx, np.arange(len(top.idx)), tol), np.ones(len(top.idx), bool)
    else:
        correct, keep = truth.correct(top.idx), truth.hard.any(axis=1)
    m = place_metrics(correct[keep], top.confidence[keep], tol)
    return {"recall_at_1": round(m.recall_at_1, 4), "auc": round(m.auc, 4),
            "average_precision": round(m.average_precision, 4), "queries_evaluated": int(keep.sum())}


def recipe_params(method: str, spec: str, seed: int) -> dict:
    """The recognizer keywords of a row: ``slam vpr``'s defaults for the descriptor (and the seed
    of the trained ones)."""
    from loop_closure.registry import recognizer_info
    from slam.pipeline.recognition import default_params

    return {**default_params(method, spec), **({"seed": seed} if recognizer_info(method).trained else {})}


def recipe(rec, augmented: np.ndarray | None) -> dict:
    """What a trained recognizer ran with: its settings (DeepSeqSLAM's dataclass) and the copies."""
    from dataclasses import asdict

    s = {k: v for k, v in asdict(rec.settings).items() if k not in ("extra", "search_params", "device")}
    if getattr(rec, "proj", None) is not None:
        s["whiten_effective"] = int(rec.proj.shape[1])  # capped by the reference's rank
    return {**s, "augmented_copies": 0 if augmented is None else len(augmented)}


def method_rows(pair: Pair, descriptor: str, d_ref: np.ndarray, d_q: np.ndarray, augmented: np.ndarray | None,
                methods=METHODS, ds_list=DS, seed: int = 0, spec: str = "patchnorm") -> list[dict]:
    """Every (method, ds) row of one pair and descriptor: (N, D) reference and (M, D) query
    descriptors, (A, N, D) augmented reference copies (for recognizers that take them) or None;
    spec: the descriptor spec (recipe defaults may depend on it). A single-frame method is fitted
    and matched once, and evaluated at each ds's tolerance."""
    from loop_closure.registry import recognizer_info
    from slam.vpr_run import build_recognizer

    rows, once = [], {}
    for ds in ds_list:
        if pair.reference.poses is None:
            truth, tol = None, {"frames": ds + EXTRA_FRAMES}
        else:
            truth, tol = pose_truth(pair.reference, pair.query, ds)
        for method in methods:
            info = recognizer_info(method)
            if method in once:
                res = once[method]
            else:
                t0 = time.perf_counter()
                rec = build_recognizer(method, ds if info.sequence else 1, None, recipe_params(method, spec, seed))
                rec.fit(d_ref, None, **({"augmented": augmented} if info.augmented else {}))
                fit_s = time.perf_counter() - t0
                top = rec.match_topk(d_q, None, k=10)
                res = (top, fit_s, time.perf_counter() - t0 - fit_s, rec)
                if not info.sequence:
                    once[method] = res
            top, fit_s, match_s, rec = res
            row = {"pair": pair.name, "dataset": pair.dataset, "seed": pair.seed, "method": method,
                   "descriptor": descriptor, "ds": ds, "frames_per_match": ds if info.sequence else 1,
                   **evaluate(top, ds, truth), "tolerance": tol, "queries": len(d_q), "reference_frames": len(d_ref),
                   "positions": "none", "tuned_on": pair.tuned_on, "tuned_note": pair.tuned_note,
                   "fit_seconds": round(fit_s, 2), "match_seconds": round(match_s, 2)}
            if info.trained:
                row["recipe"] = recipe(rec, augmented if info.augmented else None)
            if method == "deepseqslam":
                row["state_diagonal"] = state_diagonal(rec, d_ref, d_q, ds, truth)
            rows.append(row)
    return rows


def state_diagonal(rec, d_ref: np.ndarray, d_q: np.ndarray, ds: int, truth) -> dict:
    """The diagonal match on the per-frame features that DeepSeqSLAM's state holds (its PCA
    projection, hidden // ds dims a frame, side by side in the state: ``integrator_layout`` slots).
    What a plain diagonal sum reaches inside the network's own units: where DeepSeqSLAM reaches
    this but not the diagonal on the full descriptor, the shortfall is the state's size, not the
    model (a 512-unit state holds ds frames of hidden // ds dims each)."""
    from loop_closure.diagonal import DiagonalMatch

    f_ref = rec._features(d_ref)
    dm = DiagonalMatch(ds)
    dm.fit(f_ref)
    out = evaluate(dm.match_topk(rec._features(d_q), None, k=10), ds, truth)
    return {"recall_at_1": out["recall_at_1"], "auc": out["auc"], "dims_per_frame": int(f_ref.shape[1])}


class FrameMemo:
    """The images of the last ``keep`` traversals, rendered (or read) once in this process: the
    town's day reference serves three pairs and two descriptors, and the augmented copies read it
    again (rendering a town traversal takes ~20 s; the cold grid rendered each day reference nine
    times). Lazy: a descriptor found in the disk cache renders nothing."""

    def __init__(self, keep: int = 2) -> None:
        from collections import OrderedDict

        self.keep, self._frames = keep, OrderedDict()

    def image_fn(self, t: Traversal) -> Callable[[int], np.ndarray]:
        if t.key not in self._frames:
            self._frames[t.key] = {}
            while len(self._frames) > self.keep:
                self._frames.popitem(last=False)
        self._frames.move_to_end(t.key)
        frames = self._frames[t.key]

        def image(i: int) -> np.ndarray:
            if i not in frames:
                frames[i] = t.image(i)
            return frames[i]

        return image


def traversal_descriptors(t: Traversal, spec: str, cache: Path | None, memo: FrameMemo | None = None,
                          threads: int = 0) -> np.ndarray:
    """threads: the ONNX runtime's threads (0: its default, every core; a grid worker uses 1)."""
    from loop_closure.descriptors import compute_descriptors, create_descriptor

    desc = create_descriptor(spec, **({"threads": threads} if threads and spec.startswith("onnx:") else {}))
    return compute_descriptors(desc, t.image if memo is None else memo.image_fn(t), t.n, cache, t.key)


def jobs_of(args) -> list[tuple]:
    """The grid's independent jobs, longest first (the measured cold grid: Nordland ~7 min, a town
    seed's three pairs ~4 min, 7-Scenes ~3 min): the pairs that share a reference stay in one job,
    so that its frames are rendered once (``FrameMemo``)."""
    out = []
    if "nordland" in args.datasets:
        out.append(("nordland",))
    if "town" in args.datasets:
        out += [("town", seed) for seed in ((0,) if args.quick else TOWN_SEEDS)]
    if "7scenes" in args.datasets:
        out.append(("7scenes",))
    return out


def job_pairs(args, job: tuple) -> list[Pair]:
    root = Path(args.data)
    if job[0] == "nordland":
        return [nordland_pair(root, 600 if args.quick else None)]
    if job[0] == "town":
        return [town_pair(job[1], cond, 200 if args.quick else None)
                for cond in (("night",) if args.quick else TOWN_CONDITIONS)]
    return [seven_scenes_pair(root)]


def pairs(args) -> list[Pair]:
    return [p for job in jobs_of(args) for p in job_pairs(args, job)]


def run_job(args, job: tuple, threads: int = 0, emit: Callable[[dict], None] | None = None) -> list[dict]:
    """Every row of one job's pairs; emit(row) as each is made."""
    from loop_closure.deepseqslam.augment import augmented_descriptors
    from loop_closure.descriptors import create_descriptor
    from loop_closure.registry import recognizer_info
    from slam.pipeline.recognition import default_augment

    cache = None if args.no_cache else Path(args.cache)
    memo = FrameMemo()  # the reference and the query of the current pair
    rows = []
    for pair in job_pairs(args, job):
        for spec in args.descriptors:
            kind = "patchnorm" if spec == "patchnorm" else "mobilenet_onnx"
            t0 = time.perf_counter()
            d_ref = traversal_descriptors(pair.reference, spec, cache, memo, threads)
            d_q = traversal_descriptors(pair.query, spec, cache, memo, threads)
            copies = default_augment(spec) if any(recognizer_info(m).augmented for m in args.methods) else 0
            aug = None
            if copies:  # what slam vpr feeds DeepSeqSLAM with this descriptor (vpr_run.reference_augmentation)
                image = memo.image_fn(pair.reference)
                images = [image(i) for i in range(pair.reference.n)]
                desc = create_descriptor(spec, **({"threads": threads} if threads and spec.startswith("onnx:") else {}))
                aug = augmented_descriptors(desc, images, copies, args.seed)
            desc_s = time.perf_counter() - t0
            for row in method_rows(pair, kind, d_ref, d_q, aug, args.methods, args.ds, args.seed, spec):
                row["descriptor_seconds"] = round(desc_s, 1)
                rows.append(row)
                if emit is not None:
                    emit(row)
    return rows


def _worker(args, job: tuple) -> list[dict]:
    import torch

    torch.set_num_threads(1)
    return run_job(args, job, threads=1)


def _emit(args) -> Callable[[dict], None]:
    return lambda row: print(json.dumps(row) if args.json else _line(row), flush=True)


def run(args) -> list[dict]:
    """The grid; with ``args.jobs`` > 1 its jobs run in that many processes of one thread each (the
    grid is single-threaded work: 2 processes on 2 cores take ~0.55x the time of one), rows
    printed as each job ends."""
    jobs = jobs_of(args)
    if args.jobs <= 1 or len(jobs) <= 1:
        return [r for job in jobs for r in run_job(args, job, emit=_emit(args))]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    rows, emit, failed = [], _emit(args), []
    # spawn: a forked child would inherit torch's and onnxruntime's thread pools mid-state
    with ProcessPoolExecutor(max_workers=min(args.jobs, len(jobs)), mp_context=mp.get_context("spawn")) as ex:
        futures = {ex.submit(_worker, args, job): job for job in jobs}
        for f in as_completed(futures):
            try:
                done = f.result()
            except Exception as exc:  # noqa: BLE001 - the other jobs' rows are still printed
                failed.append(f"{futures[f]}: {type(exc).__name__}: {exc}")
                continue
            for row in done:
                rows.append(row)
                emit(row)
    if failed:
        raise RuntimeError(f"{len(failed)} of {len(jobs)} grid jobs failed (the others' rows are printed above): "
                           + "; ".join(failed))
    return rows


def _line(r: dict) -> str:
    return (f"{r['pair']:40s} {r['descriptor']:14s} {r['method']:12s} ds={r['ds']:<3d} "
            f"r@1={r['recall_at_1']:.3f} auc={r['auc']:.3f} n={r['queries_evaluated']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    ap.add_argument("--quick", action="store_true", help="a subset: Nordland 600 frames, town seed 0 night 200 frames, 7-Scenes")
    ap.add_argument("--data", default=str(DATA), help="data root holding nordland/ and 7scenes-redkitchen/")
    ap.add_argument("--datasets", default="nordland,town,7scenes", type=lambda s: s.split(","))
    ap.add_argument("--methods", default=",".join(METHODS), type=lambda s: s.split(","))
    ap.add_argument("--ds", default=",".join(map(str, DS)), type=lambda s: [int(v) for v in s.split(",")])
    ap.add_argument("--descriptors", default=f"patchnorm,{ONNX}", type=lambda s: s.split(","))
    ap.add_argument("--seed", type=int, default=0, help="DeepSeqSLAM's seed and the augmentation's")
    from slam.fileio import default_cache_dir

    ap.add_argument("--cache", default=str(default_cache_dir() / "descriptors"),
                    help="descriptor cache ($SLAM_CACHE/descriptors, else ~/.cache/deepseqslam/descriptors)")
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="processes, one thread each (default: 2, or 1 on one core)")
    args = ap.parse_args(argv)
    bad = [m for m in args.methods if m not in METHODS]
    if bad:
        ap.error(f"unknown methods {bad}; choose from {METHODS}")
    for name, sub in (("nordland", "nordland/summer"), ("7scenes", "7scenes-redkitchen")):
        if name in args.datasets and not (Path(args.data) / sub).is_dir():
            print(f"{name} data not found under {args.data}/{sub}", file=sys.stderr)
            return 2
    import torch

    torch.set_num_threads(1)  # shared cores: one thread is faster than two fighting (benchmarks/nordland.py)
    run(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
