"""Delta Descriptors (Garg, Harwood, Milford, RA-L/IROS 2020): how a descriptor changes over time.

The delta descriptor is the change of the descriptor over a window of L frames: (2/L) times the
sum over the newer half minus the sum over the older half. Default (``mode="centred"``, the
authors' code, oravus/DeltaDescriptors ``ops.py``): np.convolve(..., "same") of each dimension
with that kernel, i.e. the window is centred on frame t (frames t-L/2 .. t+L/2-1 for even L) and
zero-padded at both ends of the traversal; a frame whose delta's entries sum to exactly 0 takes
the raw descriptor ("a forced fix for zero-sum delta descs"). ``mode="causal"``: the newest L/2
frames minus the L/2 before, ending at t (runs online; the start repeats frame 0), all-zero deltas
take the raw descriptor. Matching is by cosine distance (the best match's distance is the PR
confidence, as the authors' code); optionally the distances are summed along the diagonal over
``ds`` frames (sequence score, velocity 1).
"""

from __future__ import annotations

import logging

import numpy as np

from loop_closure.matching import (
    _as_2d,
    StreamingRecognizer,
    DEFAULT_BLOCK_ROWS,
    TopKMatches,
    collect_full,
    collect_topk,
    diagonal_sums,
    l2_normalize,
    row_blocks,
)

log = logging.getLogger(__name__)


MODES = ("centred", "causal")


def delta_descriptors(descriptors: np.ndarray, window: int, mode: str = "centred") -> np.ndarray:
    """Delta descriptors of a traversal (see the module doc for the two modes).

    descriptors: (N, D), in traversal order; window: L >= 2 frames. Returns (N, D) float32.
    """
    x = _as_2d(descriptors, "descriptors").astype(np.float64)
    if window < 2:
        raise ValueError(f"delta window must be >= 2 frames, got {window}")
    if mode not in MODES:
        raise ValueError(f"unknown delta mode {mode!r}; choose from {', '.join(MODES)}")
    if mode == "causal":
        return _causal_delta(x, window)
    n, w = len(x), int(window)
    # Running sums (float64, exact for integer-valued descriptors) instead of a per-dimension
    # np.convolve: the "same" output t is the full convolution at t + (L-1)//2, whose kernel puts
    # +2/L on the L//2 newest frames and -2/L on the L - L//2 before; outside 0..N-1 is zero.
    c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    end = np.arange(n) + (w - 1) // 2  # newest frame of the window (full-convolution index)

    def window_sum(first: np.ndarray, last: np.ndarray) -> np.ndarray:  # sum of x[first..last], clipped
        return c[np.clip(last + 1, 0, n)] - c[np.clip(first, 0, n)]

    newer = window_sum(end - w // 2 + 1, end)
    older = window_sum(end - w + 1, end - w // 2)
    d = newer - older
    zero = d.sum(axis=1) == 0  # the authors' test (on the unscaled sums, exact for integer input)
    d *= 2.0 / w
    d[zero] = x[zero]
    return d.astype(np.float32)


def _causal_delta(x: np.ndarray, window: int) -> np.ndarray:
    h = window // 2
    n = len(x)
    # Running sums (float64) so each half-window mean is O(1) per frame.
    padded = np.concatenate([np.repeat(x[:1], 2 * h, axis=0), x])
    c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(padded, axis=0)])
    t = np.arange(n) + 2 * h  # index of frame t in padded
    newest = (c[t + 1] - c[t + 1 - h]) / h
    older = (c[t + 1 - h] - c[t + 1 - 2 * h]) / h
    d = newest - older
    zero = ~np.any(np.abs(d) > 1e-12, axis=1)
    d[zero] = x[zero]
    return d.astype(np.float32)


class DeltaDescriptors(StreamingRecognizer):
    """Delta Descriptors place recognizer (positions are ignored).

    ds: sequence length; window: delta window L (default ds, at least 2); mode: "centred" (the
    authors' code) or "causal" (online, see the module doc); sequential: also sum the
    cosine distances over ds frames along the diagonal. Scores: cosine similarity (or minus the
    mean cosine distance along the sequence when sequential), higher is better. pca: reduce the
    descriptors to this many principal axes of the reference first (faster matching).
    """

    name = "delta"

    def __init__(
        self, ds: int = 10, window: int | None = None, sequential: bool = False, block_rows: int = DEFAULT_BLOCK_ROWS,
        pca: int | None = None, mode: str = "centred",
    ) -> None:
        if ds < 1:
            raise ValueError(f"ds must be >= 1, got {ds}")
        self.ds = int(ds)
        self.window = max(2, int(window if window is not None else ds))
        if mode not in MODES:
            raise ValueError(f"unknown delta mode {mode!r}; choose from {', '.join(MODES)}")
        self.mode = mode
        self.sequential = bool(sequential)
        self.block_rows = int(block_rows)
        self.pca = pca
        self._ref: np.ndarray | None = None
        self._ref_live: np.ndarray | None = None

    def fit(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> None:
        """descriptors: (N, D) reference traversal, in order."""
        d = _as_2d(descriptors, "reference descriptors")
        # The delta is linear in the descriptor, so projecting first gives the projected delta.
        p = self._fit_projection(d, self.pca)
        self._ref = l2_normalize(delta_descriptors(p, self.window, self.mode))
        # A live query has no future frames: ``query`` compares causal deltas with causal ones
        self._ref_live = self._ref if self.mode == "causal" else l2_normalize(delta_descriptors(p, self.window, "causal"))

    @property
    def live_frames(self) -> int:
        """Frames a live window must hold (sessions give this many): the causal delta's L, and with
        ``sequential`` the ds deltas' ds + L - 1."""
        return self.ds + self.window - 1 if self.sequential and self.ds > 1 else self.window

    def query(self, window):
        """Match the newest frame of one live window (its frames end there). Causal deltas on both
        sides whatever ``mode`` is: a centred delta of the newest frame needs L/2 - 1 future frames,
        which a live window cannot have (zero-padded, it matched 2 % of the places a batch run
        did). With ``sequential`` the window must hold the ds deltas' frames, ds + L - 1."""
        from loop_closure.base import ranked_match

        self._require_fit()
        need = self.live_frames
        frames = _as_2d(window.descriptors, "query descriptors")
        if self.sequential and self.ds > 1 and len(frames) < need and window.query_idx + 1 >= need:
            raise ValueError(f"delta (sequential): a live window needs {need} frames (ds + window - 1), "
                             f"got {len(frames)}; use sequential: false in sessions")
        q = l2_normalize(delta_descriptors(self._project_query(frames), self.window, "causal"))
        s = self._scores(q, self._ref_live, (len(q) - 1, len(q)))
        top = collect_topk(iter([(0, s.astype(np.float32))]), 1, max(1, window.candidates))
        return ranked_match(window, top.idx[-1], float(top.confidence[-1]))

    def _blocks(self, descriptors: np.ndarray):
        ref = self._require_fit()
        q = _as_2d(descriptors, "query descriptors")
        q = self._project_query(q)
        q = l2_normalize(delta_descriptors(q, self.window, self.mode))
        if q.shape[1] != ref.shape[1]:
            raise ValueError(f"query descriptors have dimension {q.shape[1]}, reference {ref.shape[1]}")
        for a, b in row_blocks(len(q), self.block_rows):
            yield a, self._scores(q, ref, (a, b))

    def _scores(self, q: np.ndarray, ref: np.ndarray, rows: tuple[int, int]) -> np.ndarray:
        """Scores (b - a, N) of the unit delta rows ``q[a:b]`` against ``ref``: cosine similarity,
        or with ``sequential`` minus the mean cosine distance along the ds-frame diagonal (the
        batch blocks and the live query alike)."""
        a, b = rows
        if not self.sequential or self.ds == 1:
            return q[a:b] @ ref.T
        lo = max(0, a - self.ds + 1)
        cost = 1.0 - q[lo:b] @ ref.T  # cosine distance
        sums, terms = diagonal_sums(cost, lo, (a, b), self.ds, np.arange(self.ds)[None, :])
        # Trajectories running off the reference start score worst, not -inf.
        s = -(sums / terms[:, None].astype(np.float32))
        s[~np.isfinite(s)] = -2.0 * self.ds
        return s

    def score_blocks(self, descriptors: np.ndarray, positions: np.ndarray | None = None):
        """Yield (row_start, scores (B, N) float32) of the query traversal, a block of rows at
        a time (what ``loop_closure.route_filter`` consumes without holding (M, N))."""
        return self._blocks(descriptors)

    def match(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> np.ndarray:
        """(M, D) query traversal -> scores (M, N) float32."""
        return collect_full(self._blocks(descriptors), len(descriptors), len(self._require_fit()))

    def match_topk(self, descriptors: np.ndarray, positions: np.ndarray | None = None, k: int = 10) -> TopKMatches:
        """(M, D) query traversal -> top-k reference frames per query, streamed in blocks."""
        return collect_topk(self._blocks(descriptors), len(descriptors), k)

