"""SeqSLAM (Milford & Wyeth, ICRA 2012) as OpenSeqSLAM / pySeqSLAM compute it, vectorised and streamed.

0. (Optional) ``openseqslam_patchnorm`` (in ``loop_closure.descriptors.openseqslam``, the
   descriptor ``openseqslam``): the original preprocessing (patch z-scores rounded to integers as
   its uint8 images store them, flat patches -127: the original's NaN cast to 0).
1. Difference matrix D[q, r] between query and reference descriptors (mean absolute difference as
   in OpenSeqSLAM, or Euclidean / cosine through BLAS for speed).
2. Local contrast enhancement: each D[q, r] becomes a z-score over the reference window
   r-R/2 .. r+R/2 (R = 10) of the same query, then the matrix is shifted so its minimum is 0.
   Flat windows (std 0, identical reference frames) give 0 instead of NaN.
3. Constant-velocity search. Default (``window="centred"``, OpenSeqSLAM): ds is rounded up to
   even and a trajectory spans the ds + 1 query frames centred on the query, one velocity per
   whole-frame move floor(vmin*ds) .. floor(vmax*ds) over the window. ``window="causal"``: the ds
   frames ending at the query (runs online; ``query`` always uses it). ``velocities="vskip"``:
   vmin..vmax step vskip instead of the whole-frame moves (the variant "online" of
   benchmarks/nordland_baselines.py is causal + vskip). A cell (i, j) scores the best trajectory
   that is at reference j at query frame i (OpenSeqSLAM reports start + ds/2, the same cell for
   v = 1; both are within the ds + 10 frame tolerance).
4. Confidence: the ratio test of OpenSeqSLAM, best sum / best sum outside [best - Rwindow/2,
   best + Rwindow/2), reported as ``1 - ratio`` so that higher is more confident.

Everything runs over blocks of query rows in float32 (step 2 is local to a query row, step 3
needs the rows around a block), so only (B + ds, N) floats are alive at once. The global
minimum of step 2 is not known until the end; since every trajectory sum of n frames moves by
n * shift, the ratio is completed after the last block. The query frames at the ends of the
traversal use the part of the window that exists (OpenSeqSLAM leaves them unmatched).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from loop_closure.descriptors.openseqslam import openseqslam_patchnorm  # noqa: F401 (step 0, re-exported)
from loop_closure.matching import (
    _as_2d,
    StreamingRecognizer,
    DEFAULT_BLOCK_ROWS,
    TopKMatches,
    l2_normalize,
    move_offsets,
    offset_patterns,
    row_blocks,
    sequence_sums,
    topk_rows,
)

log = logging.getLogger(__name__)

METRICS = ("sad", "euclidean", "cosine")
WINDOWS = ("centred", "causal")
VELOCITIES = ("moves", "vskip")


@dataclass(frozen=True)
class SeqSLAMParams:
    """OpenSeqSLAM defaults (its matching.ds = 10 is the caller's ``ds``)."""

    vmin: float = 0.8
    vmax: float = 1.2
    vskip: float = 0.1  # used by velocities="vskip" only (OpenSeqSLAM's search ignores it)
    contrast_window: int = 10  # R of the local contrast enhancement
    match_window: int = 10  # Rwindow of the ratio test
    metric: str = "sad"
    pca: int | None = None  # project onto this many principal axes first (euclidean / cosine only)
    window: str = "centred"  # "centred": ds+1 frames around the query (OpenSeqSLAM); "causal": ds ending at it
    velocities: str = "moves"  # "moves": one per whole-frame move (OpenSeqSLAM); "vskip": vmin..vmax step vskip


def difference_rows(q: np.ndarray, ref: np.ndarray, metric: str, ref_sq: np.ndarray | None = None) -> np.ndarray:
    """Difference of query rows q (B, D) to every reference row ref (N, D) -> (B, N) float32."""
    if metric == "sad":
        from scipy.spatial.distance import cdist

        return (cdist(q, ref, "cityblock") / q.shape[1]).astype(np.float32)
    if metric == "euclidean":
        # ||a-b||^2 = |a|^2 + |b|^2 - 2ab: one BLAS call instead of a (B, N, D) temporary.
        sq = ref_sq if ref_sq is not None else np.einsum("ij,ij->i", ref, ref)
        d2 = np.einsum("ij,ij->i", q, q)[:, None] + sq[None, :] - 2.0 * (q @ ref.T)
        return np.sqrt(np.maximum(d2, 0.0), dtype=np.float32)
    if metric == "cosine":
        return (1.0 - l2_normalize(q) @ l2_normalize(ref).T).astype(np.float32)
    raise ValueError(f"unknown SeqSLAM metric {metric!r}; choose from {', '.join(METRICS)}")


def enhance_contrast(d: np.ndarray, window: int) -> np.ndarray:
    """Local contrast enhancement along the reference axis of difference rows d (B, N).

    Each entry becomes (d - mean) / std over the reference window r-window/2 .. r+window/2
    (clipped at the ends; sample std, ddof=1, as OpenSeqSLAM). Flat windows (std 0) give 0
    instead of NaN. Returns (B, N) float32 (not yet shifted to a zero minimum).
    """
    from scipy.ndimage import uniform_filter1d

    b, n = d.shape
    h = window // 2
    w = 2 * h + 1
    # float64: the variance is a difference of two close numbers. scipy's running-mean filter is
    # a C loop, several times faster than cumulative sums with fancy indexing on wide blocks.
    x = d.astype(np.float64)
    mean = uniform_filter1d(x, w, axis=1, mode="nearest")
    var = uniform_filter1d(x * x, w, axis=1, mode="nearest")
    var -= mean * mean
    var *= w / max(w - 1, 1)
    # The first and last h columns have clipped windows: recompute them exactly.
    for cols in (np.arange(min(h, n)), np.arange(max(n - h, min(h, n)), n)):
        for r in cols:
            lo, hi = max(0, r - h), min(n, r + h + 1)
            seg = x[:, lo:hi]
            mean[:, r] = seg.mean(axis=1)
            var[:, r] = seg.var(axis=1, ddof=1) if hi - lo > 1 else 0.0
    np.maximum(var, 0.0, out=var)
    std = np.sqrt(var, out=var)
    out = np.zeros_like(x)
    np.divide(x - mean, std, out=out, where=std > 1e-9 * np.maximum(1.0, np.abs(mean)))
    return out.astype(np.float32)


def trajectories(ds: int, p: SeqSLAMParams, window: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Query offsets (K,) and reference offsets (V, K) of the searched trajectories (see module doc)."""
    window = window or p.window
    if window == "centred":
        d = ds + ds % 2  # OpenSeqSLAM: "make sure ds is dividable by two"
        pats = move_offsets(d, p.vmin, p.vmax) if p.velocities == "moves" else offset_patterns(d + 1, p.vmin, p.vmax, p.vskip)
        h = d // 2
        return np.arange(d + 1) - h, pats - pats[:, h : h + 1]  # anchored at the query frame
    if ds == 1:
        return np.zeros(1, np.int64), np.zeros((1, 1), np.int64)
    pats = move_offsets(ds - 1, p.vmin, p.vmax) if p.velocities == "moves" else offset_patterns(ds, p.vmin, p.vmax, p.vskip)
    return -np.arange(ds), -pats  # frame k back sits pats[k] reference frames back


class SeqSLAM(StreamingRecognizer):
    """SeqSLAM place recognizer (positions are ignored).

    ds: OpenSeqSLAM's matching.ds (default window="centred": ds+1 frames around the query, ds
    rounded up to even; window="causal": the ds frames ending at the query). Scores of ``match``:
    minus the contrast-enhanced sequence difference (higher is better);
    ``match_topk(...).confidence`` is the ratio-test confidence used for PR curves. ``query``
    (online, a window ending at the newest frame) always searches causally.
    """

    name = "seqslam"

    def __init__(self, ds: int = 10, block_rows: int = DEFAULT_BLOCK_ROWS, **params) -> None:
        if ds < 1:
            raise ValueError(f"ds must be >= 1, got {ds}")
        self.ds = int(ds)
        self.params = SeqSLAMParams(**params)
        if self.params.metric not in METRICS:
            raise ValueError(f"unknown SeqSLAM metric {self.params.metric!r}; choose from {', '.join(METRICS)}")
        if self.params.pca and self.params.metric == "sad":
            raise ValueError("SeqSLAM: pca needs metric euclidean or cosine (absolute differences are not rotation invariant)")
        if self.params.window not in WINDOWS:
            raise ValueError(f"unknown SeqSLAM window {self.params.window!r}; choose from {', '.join(WINDOWS)}")
        if self.params.velocities not in VELOCITIES:
            raise ValueError(f"unknown SeqSLAM velocities {self.params.velocities!r}; choose from {', '.join(VELOCITIES)}")
        self.block_rows = int(block_rows)
        self.q_offsets, self.r_offsets = trajectories(self.ds, self.params)
        self._ref: np.ndarray | None = None
        self._ref_sq: np.ndarray | None = None

    def fit(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> None:
        """descriptors: (N, D) reference traversal, in order."""
        d = _as_2d(descriptors, "reference descriptors").astype(np.float32)
        self._ref = self._fit_projection(d, self.params.pca)
        self._ref_sq = np.einsum("ij,ij->i", self._ref, self._ref)

    def _diff_fn(self, descriptors: np.ndarray):
        ref = self._require_fit()
        q = _as_2d(descriptors, "query descriptors").astype(np.float32)
        q = self._project_query(q)
        if q.shape[1] != ref.shape[1]:
            raise ValueError(f"query descriptors have dimension {q.shape[1]}, reference {ref.shape[1]}")
        return len(q), len(ref), lambda a, b: difference_rows(q[a:b], ref, self.params.metric, self._ref_sq)

    def _blocks(self, m: int, n: int, diff_fn, offsets: tuple[np.ndarray, np.ndarray] | None = None):
        """Yield (start, sums (B, N) unshifted, terms (B,), minimum of the new enhanced rows).

        diff_fn(a, b) -> difference rows (b - a, N) of query frames a .. b-1; offsets: the
        trajectories (default: this recognizer's window).
        """
        q_off, r_off = offsets if offsets is not None else (self.q_offsets, self.r_offsets)
        qmin, qmax = int(q_off.min()), int(q_off.max())
        cache_lo, cache = 0, np.zeros((0, n), np.float32)
        for a, b in row_blocks(m, self.block_rows):
            lo, hi = max(0, a + qmin), min(m, b + qmax)
            # Reuse the enhanced rows of the previous block that this block's trajectories need;
            # each row is enhanced once, so the minimum over the new rows is the global one.
            inside = cache_lo <= lo < cache_lo + len(cache)
            keep = cache[lo - cache_lo :] if inside else cache[:0]
            start_new = lo + len(keep)
            new = enhance_contrast(diff_fn(start_new, hi), self.params.contrast_window) if hi > start_new else keep[:0]
            rows = np.concatenate([keep, new]) if len(keep) else new
            sums, terms = sequence_sums(rows, lo, (a, b), m, q_off, r_off)
            yield a, sums, terms, float(new.min()) if len(new) else np.inf
            cache_lo, cache = lo, rows

    def match(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> np.ndarray:
        """(M, D) query traversal -> scores (M, N) float32: minus the shifted sequence difference."""
        m, n, diff_fn = self._diff_fn(descriptors)
        out = np.empty((m, n), np.float32)
        terms_all = np.empty(m, np.int64)
        gmin = np.inf
        for a, sums, terms, bmin in self._blocks(m, n, diff_fn):
            out[a : a + len(sums)] = -sums
            terms_all[a : a + len(sums)] = terms
            gmin = min(gmin, bmin)
        out -= (-gmin * terms_all)[:, None].astype(np.float32)
        out[~np.isfinite(out)] = np.finfo(np.float32).min  # trajectories off the reference start
        return out

    def match_topk(self, descriptors: np.ndarray, positions: np.ndarray | None = None, k: int = 10) -> TopKMatches:
        """(M, D) -> top-k reference frames per query, with the ratio-test confidence; streamed."""
        return self._topk(*self._diff_fn(descriptors), k)

    def match_difference(self, difference: np.ndarray, k: int = 10) -> TopKMatches:
        """Sequence search on a given difference matrix (M, N) (query x reference, lower = more alike).

        Steps 2-4 only; ``fit`` is not needed. For descriptors, use ``match_topk``.
        """
        d = np.asarray(difference, dtype=np.float32)
        if d.ndim != 2:
            raise ValueError(f"difference matrix must be (M, N), got shape {d.shape}")
        return self._topk(d.shape[0], d.shape[1], lambda a, b: d[a:b], k)

    def query(self, window):
        """Match the newest frame of one window (its frames end there: a causal search)."""
        from loop_closure.base import ranked_match

        top = self._topk(*self._diff_fn(window.descriptors), max(1, window.candidates), trajectories(self.ds, self.params, "causal"))
        return ranked_match(window, top.idx[-1], float(top.confidence[-1]))

    def _topk(self, m: int, n: int, diff_fn, k: int, offsets=None) -> TopKMatches:
        idx = scores = None
        best = np.empty(m, np.float64)
        second = np.empty(m, np.float64)
        terms_all = np.empty(m, np.int64)
        gmin = np.inf
        h = self.params.match_window // 2
        for a, sums, terms, bmin in self._blocks(m, n, diff_fn, offsets):
            bi, bs = topk_rows(-sums, k)
            if idx is None:
                idx = np.zeros((m, bi.shape[1]), np.int64)
                scores = np.zeros((m, bi.shape[1]), np.float32)
            sl = slice(a, a + len(sums))
            idx[sl], scores[sl], terms_all[sl] = bi, bs, terms
            best[sl] = -bs[:, 0]
            # Second best outside [best - Rwindow/2, best + Rwindow/2) (pySeqSLAM's window), for
            # the ratio test: blank the window in place (sums is this block's own array).
            win = np.clip(bi[:, :1] + np.arange(-h, max(h, 1))[None, :], 0, n - 1)
            np.put_along_axis(sums, win, np.inf, axis=1)
            second[sl] = sums.min(axis=1)
            gmin = min(gmin, bmin)
        if idx is None:
            raise ValueError("no query frames to match")
        shift = (-gmin) * terms_all  # OpenSeqSLAM shifts the enhanced matrix to a zero minimum
        scores -= shift[:, None].astype(np.float32)
        b1, b2 = best + shift, second + shift
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(np.isfinite(b2) & (b2 > 0), b1 / b2, 1.0)
        conf = 1.0 - np.clip(np.nan_to_num(ratio, nan=1.0, posinf=1.0), 0.0, 1.0)
        # Scores of trajectories that run off the reference start are -inf: keep them finite.
        scores[~np.isfinite(scores)] = np.finfo(np.float32).min
        return TopKMatches(idx, scores, conf)

