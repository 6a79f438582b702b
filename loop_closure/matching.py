"""Streaming matching helpers shared by the recognizers: top-k per block, diagonal sequence sums.

Everything works on blocks of query rows so that a 35,768 x 35,768 problem never holds a full
(M, N) matrix: each block is (B, N) float32, and only the top-k per row is kept.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from loop_closure.base import PlaceMatch

DEFAULT_BLOCK_ROWS = 256


@dataclass(frozen=True)
class TopKMatches:
    """The k best reference places of each query frame.

    idx: (M, k) int64 reference indices, best first; scores: (M, k) float32, higher is better
    (the method's score matrix entries); confidence: (M,) float64 confidence of each top-1 match
    for PR curves (the top-1 score unless the method defines its own, e.g. SeqSLAM's ratio test).
    """

    idx: np.ndarray
    scores: np.ndarray
    confidence: np.ndarray

    def best(self) -> list[PlaceMatch]:
        return [PlaceMatch(i, int(j), float(c)) for i, (j, c) in enumerate(zip(self.idx[:, 0], self.confidence))]


def _as_2d(x: np.ndarray, what: str) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"{what} must be a non-empty (N, D) array; got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what} contain NaN or inf")
    return x


def l2_normalize(x: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Rows of x (N, D) scaled to unit L2 norm, float32 (zero rows stay zero)."""
    x = np.asarray(x, dtype=np.float32)
    n = np.linalg.norm(x, axis=1, keepdims=True)
    return x / np.maximum(n, eps)


def topk_rows(block: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Top-k columns of each row of block (B, N), best first -> idx (B, k) int64, scores (B, k)."""
    k = min(k, block.shape[1])
    if k == 1:  # argmax is ~40x cheaper than argpartition on wide rows
        i = np.argmax(block, axis=1)[:, None]
        return i.astype(np.int64), np.take_along_axis(block, i, axis=1)
    if k == block.shape[1]:
        part = np.broadcast_to(np.arange(k), (block.shape[0], k))
    else:
        part = np.argpartition(-block, k - 1, axis=1)[:, :k]
    vals = np.take_along_axis(block, part, axis=1)
    # best first, equal scores by the lower index (argmax's choice for k = 1: a tie, e.g. the all-zero
    # scores of a black tunnel frame, names the same place whatever k is)
    order = np.lexsort((part, -vals), axis=-1)
    return np.take_along_axis(part, order, axis=1).astype(np.int64), np.take_along_axis(vals, order, axis=1)


def collect_topk(blocks: Iterator[tuple[int, np.ndarray]], m: int, k: int) -> TopKMatches:
    """Run a generator of (row_start, scores (B, N)) blocks and keep the top-k of every row."""
    idx = scores = None
    for start, block in blocks:
        bi, bs = topk_rows(block, k)
        if idx is None:
            idx = np.zeros((m, bi.shape[1]), np.int64)
            scores = np.zeros((m, bi.shape[1]), np.float32)
        idx[start : start + len(block)] = bi
        scores[start : start + len(block)] = bs
    if idx is None:
        raise ValueError("no query frames to match")
    return TopKMatches(idx, scores, scores[:, 0].astype(np.float64))


def collect_full(blocks: Iterator[tuple[int, np.ndarray]], m: int, n: int) -> np.ndarray:
    """Assemble blocks into the full (M, N) float32 score matrix (small problems only)."""
    out = np.empty((m, n), np.float32)
    for start, block in blocks:
        out[start : start + len(block)] = block
    return out


def row_blocks(m: int, block_rows: int) -> Iterator[tuple[int, int]]:
    for a in range(0, m, block_rows):
        yield a, min(m, a + block_rows)


def offset_patterns(ds: int, vmin: float, vmax: float, vskip: float) -> np.ndarray:
    """Distinct reference offsets of constant-velocity trajectories over a window of ds frames.

    Frame k frames before the newest (k = 0..ds-1) sits floor(v * k) reference frames before the
    trajectory's end, for v in vmin..vmax step vskip; velocities giving the same offsets are
    searched once (as OpenSeqSLAM does). Returns (V, ds) int64.
    """
    if not (0 < vmin <= vmax) or vskip <= 0:
        raise ValueError(f"need 0 < vmin <= vmax and vskip > 0; got vmin={vmin} vmax={vmax} vskip={vskip}")
    vs = np.arange(vmin, vmax + 1e-9, vskip)
    k = np.arange(ds)
    pats = np.floor(np.outer(vs, k) + 1e-9).astype(np.int64)
    return np.unique(pats, axis=0)


def diagonal_sums(
    rows: np.ndarray, first_row: int, out_rows: tuple[int, int], ds: int, offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Best (lowest) sum along constant-velocity trajectories ending at each (query, ref) cell.

    rows: (R, N) float32 cost rows for query frames first_row .. first_row+R-1 (must cover
      out_rows[0]-ds+1 .. out_rows[1]-1, clipped at 0);
    out_rows: (a, b) the query rows to score; offsets: (V, ds) from ``offset_patterns``.
    Returns sums (b-a, N) float32 (inf where a trajectory runs off the start of the reference)
    and terms (b-a,) int64: frames summed per row (fewer than ds for the first query frames).
    """
    a, b = out_rows
    n = rows.shape[1]
    best = np.full((b - a, n), np.inf, np.float32)
    acc = np.empty((b - a, n), np.float32)
    terms = np.minimum(np.arange(a, b) + 1, ds)
    for pat in offsets:
        acc.fill(0.0)
        for k in range(ds):
            # Query frame i-k exists only for i >= k: rows below that get fewer terms.
            lo = max(a, k)
            if lo >= b:
                break
            src = rows[lo - k - first_row : b - k - first_row]
            off = int(pat[k])
            if off > 0:
                acc[lo - a :, off:] += src[:, : n - off]
                acc[lo - a :, :off] = np.inf
            else:
                acc[lo - a :] += src
        np.minimum(best, acc, out=best)
    return best, terms


def streamed_blocks(
    m: int, block_rows: int, block_fn: Callable[[int, int], np.ndarray]
) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (start, block_fn(a, b)) over query row blocks."""
    for a, b in row_blocks(m, block_rows):
        yield a, block_fn(a, b)


@dataclass(frozen=True)
class PCAProjection:
    """Linear dimension reduction fitted on a reference traversal: x -> (x - mean) @ components.T.

    mean: (D,) float32; components: (d, D) float32, orthonormal rows (principal axes).
    Matching cost is linear in the descriptor size, so d = 512 instead of 2048 makes the big
    (M, N) products 4x cheaper.
    """

    mean: np.ndarray
    components: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, dims: int, max_rows: int = 8000, seed: int = 0) -> "PCAProjection":
        """Principal axes of x (N, D) from at most ``max_rows`` evenly spread rows (exact SVD)."""
        x = np.asarray(x, dtype=np.float32)
        if not 1 <= dims <= x.shape[1]:
            raise ValueError(f"pca: dims must be in 1..{x.shape[1]}, got {dims}")
        rows = x if len(x) <= max_rows else x[np.linspace(0, len(x) - 1, max_rows).astype(int)]
        mean = rows.mean(axis=0)
        # Top eigenvectors of the D x D covariance only (LAPACK evr with an index subset): cheaper
        # than a full eigendecomposition or an SVD of the rows.
        from scipy.linalg import eigh

        c = rows - mean
        d = x.shape[1]
        w, v = eigh((c.T @ c).astype(np.float64), subset_by_index=[d - dims, d - 1], driver="evr")
        comps = v[:, np.argsort(w)[::-1]].T.astype(np.float32)
        return cls(mean.astype(np.float32), np.ascontiguousarray(comps))

    def apply(self, x: np.ndarray) -> np.ndarray:
        """(M, D) -> (M, d) float32."""
        return (np.asarray(x, dtype=np.float32) - self.mean) @ self.components.T


class StreamingRecognizer:
    """What the block-streaming baselines share: ``query`` through ``match_topk`` on the window,
    and the fitted-reference check. Subclasses set ``name`` and fill ``self._ref`` in ``fit``."""

    name = "recognizer"
    _ref: np.ndarray | None = None
    _proj: "PCAProjection | None" = None

    def _fit_projection(self, reference: np.ndarray, dims: int | None) -> np.ndarray:
        """Fit the optional PCA on the (N, D) reference and return it projected."""
        self._proj = PCAProjection.fit(reference, dims) if dims else None
        return self._project(reference)

    def _project(self, d: np.ndarray) -> np.ndarray:
        return d if self._proj is None else self._proj.apply(d)

    def _project_query(self, q: np.ndarray) -> np.ndarray:
        """Project query descriptors of the reference's raw dimension (already-projected pass through)."""
        if self._proj is not None and q.shape[1] == self._proj.mean.shape[0]:
            return self._proj.apply(q)
        return q

    def _normalized_query(self, descriptors: np.ndarray) -> np.ndarray:
        """(M, D) query descriptors projected like the reference and L2-normalised (M, D')."""
        ref = self._require_fit()
        q = l2_normalize(self._project_query(_as_2d(descriptors, "query descriptors")))
        if q.shape[1] != ref.shape[1]:
            raise ValueError(f"query descriptors have dimension {q.shape[1]}, reference {ref.shape[1]}")
        return q

    # Subclasses that stream their scores define ``_blocks(descriptors)`` -> (row_start, (B, N)).
    def score_blocks(self, descriptors: np.ndarray, positions: np.ndarray | None = None):
        """Yield (row_start, scores (B, N) float32) of the query traversal (M, D), a block of rows at
        a time (what ``loop_closure.route_filter`` consumes without holding (M, N))."""
        return self._blocks(descriptors)

    def match(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> np.ndarray:
        """(M, D) query traversal -> scores (M, N) float32."""
        return collect_full(self._blocks(descriptors), len(descriptors), len(self._require_fit()))

    def match_topk(self, descriptors: np.ndarray, positions: np.ndarray | None = None, k: int = 10) -> "TopKMatches":
        """(M, D) query traversal -> the k best reference places per query frame, streamed in blocks."""
        return collect_topk(self._blocks(descriptors), len(descriptors), k)

    def query(self, window):
        """Match the newest frame of one window (its ds frames form the sequence)."""
        from loop_closure.base import ranked_match

        top = self.match_topk(window.descriptors, k=max(1, window.candidates))
        return ranked_match(window, top.idx[-1], float(top.confidence[-1]))

    def _require_fit(self) -> np.ndarray:
        if self._ref is None:
            raise RuntimeError(f"{self.name}: call fit() with the reference descriptors first")
        return self._ref


def move_offsets(ds: int, vmin: float, vmax: float) -> np.ndarray:
    """Reference offsets of OpenSeqSLAM's trajectories over ds + 1 frames (k = 0..ds).

    OpenSeqSLAM searches one velocity per whole-frame move over the window, v = move / ds for
    move = floor(vmin * ds) .. floor(vmax * ds) (pySeqSLAM's reading; vskip is not used), and frame
    k sits floor(k * v) after the trajectory's start. Returns (V, ds + 1) int64, duplicates removed.
    """
    if not (0 < vmin <= vmax):
        raise ValueError(f"need 0 < vmin <= vmax; got vmin={vmin} vmax={vmax}")
    moves = np.arange(int(np.floor(vmin * ds + 1e-9)), int(np.floor(vmax * ds + 1e-9)) + 1)
    k = np.arange(ds + 1)
    pats = np.floor(np.outer(moves / ds, k) + 1e-9).astype(np.int64)
    return np.unique(pats, axis=0)


def sequence_sums(
    rows: np.ndarray, first_row: int, out_rows: tuple[int, int], m: int, q_offsets: np.ndarray, r_offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Best (lowest) sum of cost rows along straight trajectories anchored at each (query, ref) cell.

    The trajectory of cell (i, j) and pattern v visits (i + q_offsets[k], j + r_offsets[v, k]).
    rows: (R, N) float32 cost rows of query frames first_row .. first_row+R-1 (covering every
      visited query row that lies in 0 .. m-1); out_rows: (a, b) query rows to score; m: number of
      query frames (terms outside 0 .. m-1 are left out, so edge rows get fewer terms);
      q_offsets: (K,) int; r_offsets: (V, K) int.
    Returns sums (b-a, N) float32 (inf where a trajectory leaves the reference) and terms (b-a,)
    int64, the frames summed per row.
    """
    a, b = out_rows
    n = rows.shape[1]
    best = np.full((b - a, n), np.inf, np.float32)
    acc = np.empty((b - a, n), np.float32)
    i = np.arange(a, b)
    terms = sum(((i + int(q) >= 0) & (i + int(q) < m)).astype(np.int64) for q in q_offsets)
    for pat in r_offsets:
        acc.fill(0.0)
        for q, r in zip(q_offsets, pat):
            q, r = int(q), int(r)
            lo, hi = max(a, -q), min(b, m - q)
            if lo >= hi:
                continue
            src = rows[lo + q - first_row : hi + q - first_row]
            dst = acc[lo - a : hi - a]
            if abs(r) >= n:
                dst[:] = np.inf
            elif r > 0:
                dst[:, : n - r] += src[:, r:]
                dst[:, max(n - r, 0) :] = np.inf
            elif r < 0:
                dst[:, -r:] += src[:, : n + r]
                dst[:, : min(-r, n)] = np.inf
            else:
                dst += src
        np.minimum(best, acc, out=best)
    return best, terms
