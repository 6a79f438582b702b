"""Single-frame retrieval: cosine similarity of one query descriptor to every reference one."""

from __future__ import annotations

import logging

import numpy as np

from loop_closure.base import PlaceMatch, QueryWindow
from loop_closure.matching import (
    StreamingRecognizer,
    _as_2d,
    DEFAULT_BLOCK_ROWS,
    TopKMatches,
    collect_full,
    collect_topk,
    l2_normalize,
    streamed_blocks,
)

log = logging.getLogger(__name__)


class SingleFrame(StreamingRecognizer):
    """Nearest reference frame by cosine similarity (the ds = 1 baseline; positions are ignored).

    Scores are cosine similarities in [-1, 1]; the confidence of a match is its similarity.
    pca: reduce descriptors to this many principal axes of the reference first (faster).
    """

    name = "single"

    def __init__(self, ds: int = 1, block_rows: int = DEFAULT_BLOCK_ROWS, pca: int | None = None) -> None:
        self.ds = 1  # a single frame, whatever the caller's sequence length
        self.block_rows = int(block_rows)
        self.pca = pca
        self._ref: np.ndarray | None = None

    def fit(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> None:
        """descriptors: (N, D) reference descriptors."""
        d = _as_2d(descriptors, "reference descriptors")
        self._ref = l2_normalize(self._fit_projection(d, self.pca))

    def _blocks(self, descriptors: np.ndarray):
        ref = self._require_fit()
        q = self._normalized_query(descriptors)
        return streamed_blocks(len(q), self.block_rows, lambda a, b: q[a:b] @ ref.T)

    def score_blocks(self, descriptors: np.ndarray, positions: np.ndarray | None = None):
        """Yield (row_start, cosine similarities (B, N) float32) of the query traversal, a block of rows at
        a time (what ``loop_closure.route_filter`` consumes without holding (M, N))."""
        return self._blocks(descriptors)

    def match(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> np.ndarray:
        """(M, D) -> cosine similarities (M, N) float32."""
        return collect_full(self._blocks(descriptors), len(descriptors), len(self._require_fit()))

    def match_topk(self, descriptors: np.ndarray, positions: np.ndarray | None = None, k: int = 10) -> TopKMatches:
        """(M, D) -> the k most similar reference frames of each query, streamed in blocks."""
        return collect_topk(self._blocks(descriptors), len(descriptors), k)

    def query(self, window: QueryWindow) -> PlaceMatch:
        top = self.match_topk(window.descriptors[-1:], k=1)
        return PlaceMatch(window.query_idx, int(top.idx[0, 0]), float(top.confidence[0]))
