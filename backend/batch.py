"""Batch optimisation over the pose graph's factors: Levenberg-Marquardt or GNC (offline runs)."""

from __future__ import annotations

import logging
import time

from backend.errors import BackendError

from backend import factors as F
from backend.types import BatchStats

log = logging.getLogger(__name__)

OUTLIER_KINDS = ("place", "place_position", "gps")  # what GNC may reject; the rest are known inliers


def run_batch(graph, method: str = "lm") -> BatchStats:
    """Optimise ``graph`` (a backend.graph.PoseGraph) in batch and rebuild its iSAM2 at the result."""
    import gtsam

    if method not in ("lm", "gnc"):
        raise ValueError(f"batch method must be 'lm' or 'gnc', got {method!r}")
    graph._maybe_gauge_prior()
    recs = [r for r in graph.records if not r.waits_on and not r.rejected]
    values = gtsam.Values()
    keys = set()
    for r in recs:
        keys.update(int(k) for k in r.factor.keys())
    for k in keys:
        values.insert(k, F.to_pose3(graph._value(k)))
    robust_graph = gtsam.NonlinearFactorGraph()
    for r in recs:
        robust_graph.add(r.factor)
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(graph.params.batch_max_iterations)
    initial_error = robust_graph.error(values)
    t0 = time.perf_counter()
    outliers: list[int] = []
    if method == "lm":
        opt = gtsam.LevenbergMarquardtOptimizer(robust_graph, values, lm)
        result = opt.optimize()
        iterations = int(opt.iterations())
        if iterations >= graph.params.batch_max_iterations:
            log.warning("batch lm: stopped at the iteration cap (%d) before converging (error %.4g); "
                        "raise batch_max_iterations if the result looks unfinished", iterations, opt.error())
    else:
        # GNC needs the plain (non-robust) factors: it applies its own graduated TLS weights
        custom = [r.kind for r in recs if isinstance(r.plain, gtsam.CustomFactor)]
        if custom:
            # GncLMOptimizer clones every factor and gtsam's Python CustomFactor has no clone().
            raise BackendError(
                f"GNC cannot optimise this graph: it holds {len(custom)} appearance-only (position) "
                f"factors, which gtsam's GNC cannot copy; use optimize_batch('lm') (robust kernels)"
            )
        plain_graph = gtsam.NonlinearFactorGraph()
        inliers = []
        for n, r in enumerate(recs):
            plain_graph.add(r.plain)
            if r.kind not in OUTLIER_KINDS:
                inliers.append(n)
        gp = gtsam.GncLMParams(lm)
        gp.setLossType(gtsam.GncLossType.TLS)
        gp.setKnownInliers(inliers)
        opt = gtsam.GncLMOptimizer(plain_graph, values, gp)
        result = opt.optimize()
        weights = opt.getWeights()
        iterations = -1  # gtsam's Python API does not expose GNC's iteration count
        for n, r in enumerate(recs):
            if r.kind in OUTLIER_KINDS and weights[n] < 0.5:
                r.rejected = True
                if r.place_index is not None:
                    outliers.append(r.place_index)
    seconds = time.perf_counter() - t0
    kept = gtsam.NonlinearFactorGraph()
    for r in recs:
        if not r.rejected:
            kept.add(r.factor)
    final_error = kept.error(result)
    _rebuild_isam(graph, recs, result)
    log.info("batch %s: error %.4g -> %.4g in %.2f s, %d outliers", method, initial_error, final_error, seconds, len(outliers))
    return BatchStats(method, float(initial_error), float(final_error), iterations, seconds, outliers)


def _rebuild_isam(graph, recs, result) -> None:
    """A fresh iSAM2 holding every kept factor, linearised at the batch result."""
    import gtsam

    fg = gtsam.NonlinearFactorGraph()
    for r in recs:
        if not r.rejected:
            fg.add(r.factor)
            r.inserted = True
    graph._isam = graph._new_isam()
    graph._isam.update(fg, result)
    graph._in_isam = set(int(k) for k in result.keys())
    for k in graph._in_isam:
        graph._new_values.pop(k, None)
    graph._queue = []
    graph._estimate = None
