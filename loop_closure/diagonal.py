"""Diagonal sequence match: the mean cosine similarity of the last ds frames along velocity 1.

The plain sequence baseline every sequence method is held to (any descriptor, any ds). For query
frame k and reference place j,

    score(k, j) = mean over t = 0 .. ds-1 of cos(query[k - t], ref[j - t]),

using only the terms where both k - t >= 0 and j - t >= 0. The window ends at the query (causal,
as a live session sees it), so the first query frames and the first reference places average
fewer terms; at ds = 1 it is single-frame retrieval. Top-1 is argmax over j; the confidence of a
match is its score (a mean cosine similarity in [-1, 1]).

The (M, N) similarity matrix is never held: query rows are scored in blocks, each block's
similarities (B + ds - 1, N) come from one matrix product, and the diagonal is ds shifted adds.
"""

from __future__ import annotations

import logging

import numpy as np

from loop_closure.base import PlaceMatch, QueryWindow, ranked_match
from loop_closure.matching import DEFAULT_BLOCK_ROWS, TopKMatches, collect_topk, row_blocks
from loop_closure.single import SingleFrame

log = logging.getLogger(__name__)


def diagonal_means(similarity: np.ndarray, ds: int, first_row: int = 0, out_rows: tuple[int, int] | None = None) -> np.ndarray:
    """Mean of ``similarity`` along the velocity-1 diagonal of ds cells ending at each cell.

    similarity: (R, N) rows of query frames first_row .. first_row+R-1 against N reference
      places (higher = more alike); it must hold every row from max(0, out_rows[0] - ds + 1) on.
    out_rows: (a, b) the query frames to score (default: all rows given, first_row .. first_row+R-1).
    Returns (b - a, N) float32; cell (i, j) averages min(i, j, ds - 1) + 1 terms (query frames
    before 0 and reference places before 0 do not exist).
    """
    s = np.asarray(similarity, dtype=np.float32)
    if s.ndim != 2:
        raise ValueError(f"similarity must be (R, N), got shape {s.shape}")
    if ds < 1:
        raise ValueError(f"ds must be >= 1, got {ds}")
    a, b = out_rows if out_rows is not None else (first_row, first_row + len(s))
    if not (0 <= first_row and 0 <= a <= b and max(0, a - ds + 1) >= first_row and b - first_row <= len(s)):
        raise ValueError(f"similarity rows {first_row}..{first_row + len(s) - 1} do not cover frames "
                         f"{max(0, a - ds + 1)}..{b - 1} (rows {a}..{b - 1} with ds {ds})")
    n = s.shape[1]
    acc = s[a - first_row : b - first_row].copy()
    for t in range(1, min(ds, n)):  # ref place j - t exists only for j >= t: t < n
        lo = max(a, t)  # query frame i - t exists only for i >= t
        if lo >= b:
            break
        acc[lo - a :, t:] += s[lo - t - first_row : b - t - first_row, : n - t]
    # Terms per cell: min(query cap, j + 1); the query cap holds for every column j >= ds - 1,
    # so only the first ds - 1 columns need their own divisor (no (B, N) count array).
    cap = (np.minimum(np.arange(a, b), ds - 1) + 1).astype(np.float32)[:, None]
    cols = min(ds - 1, n)
    acc[:, :cols] /= np.minimum(cap, np.arange(1, cols + 1, dtype=np.float32)[None, :])
    acc[:, cols:] /= cap
    return acc


class DiagonalMatch(SingleFrame):
    """Velocity-1 diagonal sequence match of cosine similarities (positions are ignored).

    ds: sequence length (frames ending at the query); block_rows: query rows scored at once;
    pca: reduce descriptors to this many principal axes of the reference first (faster).
    Scores: mean cosine similarity along the diagonal (see the module doc), higher is better;
    the confidence of a top-1 match is its score. Fitted like single-frame retrieval (its
    similarities are what the diagonal averages).
    """

    name = "diagonal"

    def __init__(self, ds: int = 10, block_rows: int = DEFAULT_BLOCK_ROWS, pca: int | None = None) -> None:
        if ds < 1:
            raise ValueError(f"ds must be >= 1, got {ds}")
        if block_rows < 1:
            raise ValueError(f"block_rows must be >= 1, got {block_rows}")
        self.ds = int(ds)
        self.block_rows = int(block_rows)
        self.pca = pca
        self._ref: np.ndarray | None = None

    def _blocks(self, descriptors: np.ndarray):
        ref = self._require_fit()
        q = self._normalized_query(descriptors)
        for a, b in row_blocks(len(q), self.block_rows):
            # The ds - 1 frames before the block are recomputed: cheaper than carrying them over
            # for any block much taller than ds.
            lo = max(0, a - self.ds + 1)
            yield a, diagonal_means(q[lo:b] @ ref.T, self.ds, lo, (a, b))

    def match_topk(self, descriptors: np.ndarray, positions: np.ndarray | None = None, k: int = 10) -> TopKMatches:
        """(M, D) -> the k best reference places per query frame, exact, streamed in blocks. (Not
        single-frame retrieval's FAISS search: a diagonal mean is an inner product of stacked
        ds-frame windows, an index ds times the reference's size.)"""
        return collect_topk(self._blocks(descriptors), len(descriptors), k)

    def query(self, window: QueryWindow) -> PlaceMatch:
        """The best place for the newest frame of ``window`` (its last ds frames form the sequence;
        a shorter window, at the start of a session, uses the frames it has)."""
        q = self._normalized_query(window.descriptors[-self.ds :])
        row = diagonal_means(q @ self._require_fit().T, self.ds, 0, (len(q) - 1, len(q)))[0]
        k = max(1, min(window.candidates, len(row)))
        idx = np.argpartition(-row, k - 1)[:k] if k > 1 else np.array([int(np.argmax(row))])
        idx = idx[np.argsort(-row[idx], kind="stable")]
        return ranked_match(window, idx, float(row[idx[0]]))
