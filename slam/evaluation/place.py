"""Place-recognition metrics: PR curve over match confidence, AUC, average precision, recall@N.

Two conventions are reported side by side, because VPR papers differ:

- ``auc``: area under the precision-recall curve where recall = correct accepted matches / ALL
  queries (a query whose top-1 is wrong can never be recalled), so ``auc <= recall_at_1``. This
  is the usual VPR convention and the one used for the baselines' reference numbers.
- ``average_precision``: ``sklearn.metrics.average_precision_score`` over the top-1 matches with
  labels = correct, i.e. recall = correct accepted / all correct top-1 matches.

Correctness of a match is decided by the caller-provided ground truth: either a true reference
index per query (frame tolerance along the reference, e.g. Nordland where gt index = query index),
or positions (within D metres). Pure numpy + scikit-learn.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import asdict, dataclass

import numpy as np

log = logging.getLogger(__name__)

RECALL_NS = (1, 5, 10)


def tolerance_frames(ds: int, extra: int = 10) -> int:
    """The paper's tolerance: a top match is correct within +-(ds + 10) frames."""
    return int(ds) + int(extra)


@dataclass(frozen=True)
class PRCurve:
    """Precision-recall curve over the match confidence (recall over all queries).

    precision, recall: (K,) float64, ordered by decreasing threshold, starting at (recall 0,
      precision 1) as scikit-learn does; thresholds: (K-1,) the confidence of each operating point.
    """

    precision: np.ndarray
    recall: np.ndarray
    thresholds: np.ndarray


@dataclass(frozen=True)
class PlaceMetrics:
    """Summary of a place-recognition run (JSON-ready via ``to_json``)."""

    auc: float
    average_precision: float
    recall_at_1: float
    recall_at_5: float | None
    recall_at_10: float | None
    precision_at_100_recall: float
    tolerance_frames: int
    frames: int
    correct: int
    queries_with_truth: int | None = None  # the recalls' denominator (None: every query)

    def to_json(self) -> dict:
        return asdict(self)


def gt_index_from_positions(query_positions: np.ndarray, ref_positions: np.ndarray) -> np.ndarray:
    """True reference index of each query: its nearest reference position.

    query_positions: (M, d), ref_positions: (N, d) (d = 2 or 3, metres) -> (M,) int64.
    """
    from sklearn.neighbors import NearestNeighbors

    q = np.asarray(query_positions, dtype=np.float64)
    r = np.asarray(ref_positions, dtype=np.float64)
    if q.ndim != 2 or r.ndim != 2 or q.shape[1] != r.shape[1]:
        raise ValueError(f"positions must be (M, d) and (N, d) with the same d; got {q.shape} and {r.shape}")
    nn = NearestNeighbors(n_neighbors=1).fit(r)
    return nn.kneighbors(q, return_distance=False)[:, 0].astype(np.int64)


def nearest_within(query_positions: np.ndarray, ref_positions: np.ndarray, tolerance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Each query's nearest reference (``gt_index_from_positions``) and whether it lies within
    ``tolerance_m``: (M,) int64, (M,) bool. A query without one has no true place to find (the
    recall's denominator counts the others)."""
    near = gt_index_from_positions(query_positions, ref_positions)
    d = np.linalg.norm(np.asarray(ref_positions, np.float64)[near] - np.asarray(query_positions, np.float64), axis=1)
    return near, d <= tolerance_m


def correct_by_frames(ref_idx: np.ndarray, gt_idx: np.ndarray, tolerance: int) -> np.ndarray:
    """Matches within ``tolerance`` frames of the true reference index.

    ref_idx: (M,) or (M, k) matched reference indices; gt_idx: (M,) true indices (-1: none) ->
    bool array shaped like ref_idx.
    """
    ref_idx = np.asarray(ref_idx)
    gt = np.asarray(gt_idx).reshape(-1, *([1] * (ref_idx.ndim - 1)))
    if gt.shape[0] != ref_idx.shape[0]:
        raise ValueError(f"{ref_idx.shape[0]} matches but {gt.shape[0]} ground-truth indices")
    return (np.abs(ref_idx - gt) <= tolerance) & (gt >= 0)


def correct_by_distance(
    ref_idx: np.ndarray, query_positions: np.ndarray, ref_positions: np.ndarray, max_distance_m: float
) -> np.ndarray:
    """Matches whose reference position is within ``max_distance_m`` of the query's position.

    ref_idx: (M,) or (M, k); query_positions: (M, d); ref_positions: (N, d) -> bool like ref_idx.
    """
    ref_idx = np.asarray(ref_idx)
    q = np.asarray(query_positions, dtype=np.float64)
    r = np.asarray(ref_positions, dtype=np.float64)
    qq = q.reshape(q.shape[0], *([1] * (ref_idx.ndim - 1)), q.shape[1])
    return np.linalg.norm(r[ref_idx] - qq, axis=-1) <= max_distance_m


def pr_curve(confidence: np.ndarray, correct: np.ndarray, n_queries: int | None = None) -> PRCurve:
    """PR curve of top-1 matches over their confidence, recall over all ``n_queries``.

    confidence: (M,) higher = more confident; correct: (M,) bool; n_queries defaults to M.
    Ties in confidence form one operating point (accepted or rejected together).
    """
    from sklearn.metrics import precision_recall_curve

    conf, corr = _check(confidence, correct)
    n = len(conf) if n_queries is None else int(n_queries)
    n_pos = int(corr.sum())
    if n_pos == 0:
        # sklearn's recall is undefined without positives; every operating point has recall 0.
        thr = np.unique(conf)[::-1]
        return PRCurve(np.r_[1.0, np.zeros(len(thr))], np.zeros(len(thr) + 1), thr)
    precision, recall, thresholds = precision_recall_curve(corr, conf)
    # sklearn orders by increasing threshold and ends at (recall 0, precision 1); reverse it.
    return PRCurve(precision[::-1].copy(), recall[::-1] * (n_pos / n), thresholds[::-1].copy())


def auc_all_queries(confidence: np.ndarray, correct: np.ndarray, n_queries: int | None = None) -> float:
    """Trapezoidal area under the PR curve with recall over all queries (<= recall@1)."""
    from sklearn.metrics import auc

    curve = pr_curve(confidence, correct, n_queries)
    if not np.any(curve.recall > 0):
        return 0.0
    return float(auc(curve.recall, curve.precision))


def precision_at_100_recall(confidence: np.ndarray, correct: np.ndarray) -> float:
    """Precision when the threshold is low enough to accept every correct top-1 match.

    (Recall here is over the correct top-1 matches, as in the Delta Descriptors evaluation; with
    recall over all queries, 100 % is reachable only when every top-1 is correct.)
    """
    conf, corr = _check(confidence, correct)
    if not corr.any():
        return 0.0
    accepted = conf >= conf[corr].min()
    return float(corr[accepted].sum() / accepted.sum())


def place_metrics(correct_topk: np.ndarray, confidence: np.ndarray, tolerance: int,
                  has_truth: np.ndarray | None = None) -> PlaceMetrics:
    """All metrics from the correctness of each query's top-k matches.

    correct_topk: (M, k) bool, column 0 = the top-1 match (k >= 1; recall@5/10 are None when k is
      smaller); confidence: (M,) confidence of each query's top-1 match, higher = more confident;
    tolerance: the frame (or metre) tolerance that decided correctness, recorded in the result;
    has_truth: (M,) bool, the queries that have a true reference at all (None: every query). The
      recalls (and the AUC's recall axis) count only those, as in the VPR tutorial's evaluation
      (Schubert et al. 2023: recall over the queries with a ground-truth match); the matches of
      the others stay in the precision as wrong ones.
    """
    from sklearn.metrics import average_precision_score

    c = np.asarray(correct_topk, dtype=bool)
    if c.ndim == 1:
        c = c[:, None]
    top1 = c[:, 0]
    conf, _ = _check(confidence, top1)
    m = len(top1)
    if m == 0:
        raise ValueError("no queries to evaluate")
    if has_truth is None:
        n_true = m
    else:
        has = np.asarray(has_truth, dtype=bool).ravel()
        if has.shape != (m,):
            raise ValueError(f"has_truth: expected ({m},) for {m} queries, got {has.shape}")
        if (c.any(axis=1) & ~has).any():
            raise ValueError("a query without a true reference has a correct match")
        n_true = int(has.sum())
    recalls = {n: ((float(c[:, :n].any(axis=1).sum() / n_true) if n_true else 0.0) if c.shape[1] >= n else None)
               for n in RECALL_NS}
    if top1.any():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ap = float(average_precision_score(top1, conf))
    else:
        ap = 0.0
    return PlaceMetrics(
        auc=auc_all_queries(conf, top1, n_queries=n_true) if n_true else 0.0,
        average_precision=ap,
        recall_at_1=float(recalls[1]),
        recall_at_5=recalls[5],
        recall_at_10=recalls[10],
        precision_at_100_recall=precision_at_100_recall(conf, top1),
        tolerance_frames=int(tolerance),
        frames=m,
        correct=int(top1.sum()),
        queries_with_truth=None if has_truth is None else n_true,
    )


def _check(confidence: np.ndarray, correct: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    conf = np.asarray(confidence, dtype=np.float64).ravel()
    corr = np.asarray(correct, dtype=bool).ravel()
    if conf.shape != corr.shape:
        raise ValueError(f"confidence has {conf.size} entries but correct has {corr.size}")
    if not np.all(np.isfinite(conf)):
        raise ValueError("confidence contains NaN or inf; a recognizer must give finite scores")
    return conf, corr
