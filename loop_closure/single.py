"""Single-frame retrieval: cosine similarity of one query descriptor to every reference one.

The top-k search is exact (a (B, N) product per block) or, from ``search_params.min_places``
places on with ``search="auto"`` (or always with ``"faiss"``), a FAISS index over the unit
reference descriptors (``loop_closure.search``): a cosine is an inner product of unit vectors.
The full score matrix (``match``, ``score_blocks``) is always exact.
"""

from __future__ import annotations

import logging

import numpy as np

from loop_closure.base import PlaceMatch, QueryWindow, ranked_match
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
from loop_closure.search import SearchConfig

log = logging.getLogger(__name__)


class SingleFrame(StreamingRecognizer):
    """Nearest reference frame by cosine similarity (the ds = 1 baseline; positions are ignored).

    Scores are cosine similarities in [-1, 1]; the confidence of a match is its similarity (the
    FAISS search rescores its candidates exactly: the same confidence wherever it finds the same
    top-1). pca: reduce descriptors to this many principal axes of the reference first (faster);
    search / search_params: ``loop_closure.search.SearchConfig`` (exact | faiss | auto).
    """

    name = "single"

    def __init__(self, ds: int = 1, block_rows: int = DEFAULT_BLOCK_ROWS, pca: int | None = None,
                 search: str = "auto", search_params: dict | None = None) -> None:
        self.ds = 1  # a single frame, whatever the caller's sequence length
        self.block_rows = int(block_rows)
        self.pca = pca
        self.search = SearchConfig.of(search, search_params)
        self._ref: np.ndarray | None = None
        self._index = None  # search.InnerProductIndex over self._ref, built on first use

    def fit(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> None:
        """descriptors: (N, D) reference descriptors."""
        d = _as_2d(descriptors, "reference descriptors")
        self._ref = l2_normalize(self._fit_projection(d, self.pca))
        self._index = None

    def place_index(self):
        """The FAISS index over the reference (built here on first use, kept until the next fit)."""
        from loop_closure.search import InnerProductIndex

        ref = self._require_fit()
        if self._index is None or self._index.weights is not ref:
            self._index = InnerProductIndex(ref, None, self.search)
        return self._index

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
        """(M, D) -> the k most similar reference frames of each query: exact, streamed in blocks,
        or by the FAISS index (``search``)."""
        if self.search.resolve(len(self._require_fit())) == "faiss":
            idx, sc = self.place_index().search(self._normalized_query(descriptors), k)
            return TopKMatches(idx, sc, sc[:, 0].astype(np.float64))
        return collect_topk(self._blocks(descriptors), len(descriptors), k)

    def query(self, window: QueryWindow) -> PlaceMatch:
        top = self.match_topk(window.descriptors[-1:], k=max(1, window.candidates))
        return ranked_match(window, top.idx[0], float(top.confidence[0]))
