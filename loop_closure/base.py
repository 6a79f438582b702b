"""Public types of loop_closure: PlaceRecognizer, PlaceMatch, QueryWindow, Descriptor."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class PlaceMatch:
    """The reference place a query names.

    query_idx: index of the query frame (the last frame of its window).
    ref_idx: index of the matched reference frame (place).
    score: confidence, higher is more confident (comparable within one method).
    alternatives: the next-best places, best first (as many as the window asked for, less one).
    scores: (N,) float32 scores of every place, as a row of ``match`` gives them, when the window
      asked for them (``QueryWindow.scores``) and the recognizer has them at no extra search
      (else None): a session keeps them for its score-matrix plot instead of matching again.
    """

    query_idx: int
    ref_idx: int
    score: float
    alternatives: tuple[int, ...] = ()
    scores: np.ndarray | None = None


@dataclass(frozen=True)
class QueryWindow:
    """The last ``ds`` frames of a query traversal.

    descriptors: (ds, D) float32, oldest first.
    positions: (ds, 2) float32 or None: the position input (its meaning is the caller's choice:
      GPS, odometry relative to the window start, map-frame estimate).
    query_idx: index of the newest frame.
    candidates: how many places the caller wants ranked (the best one and its alternatives).
    scores: the caller also wants every place's score (``PlaceMatch.scores``), where cheap.
    """

    descriptors: np.ndarray
    positions: np.ndarray | None
    query_idx: int
    candidates: int = 1
    scores: bool = False


@runtime_checkable
class PlaceRecognizer(Protocol):
    """Fit on one reference traversal, then name the reference place of query windows.

    ``fit``: descriptors (N, D), positions (N, 2) or None.
    ``query``: one window -> best PlaceMatch.
    ``match``: a whole query traversal (M, D) (+ positions (M, 2)) -> scores (M, N), higher is
      better, where row i scores the window ending at query frame i (the first ds-1 rows use the
      frames available).
    """

    name: str
    ds: int

    def fit(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> None: ...

    def query(self, window: QueryWindow) -> PlaceMatch: ...

    def match(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> np.ndarray: ...


@runtime_checkable
class Descriptor(Protocol):
    """A global image descriptor: images (H, W) or (H, W, 3) uint8 -> (D,) float32."""

    name: str
    dim: int

    def compute(self, image: np.ndarray) -> np.ndarray: ...


def ranked_match(window: QueryWindow, idx, confidence: float, scores: np.ndarray | None = None) -> PlaceMatch:
    """The PlaceMatch of a query window from its ranked places ``idx`` (best first)."""
    idx = [int(i) for i in np.asarray(idx).ravel()[: max(1, window.candidates)]]
    return PlaceMatch(int(window.query_idx), idx[0], float(confidence), tuple(idx[1:]), scores)


def best_matches(scores: np.ndarray) -> list[PlaceMatch]:
    """Top-1 match per row of a score matrix (M, N)."""
    idx = np.argmax(scores, axis=1)
    return [PlaceMatch(int(i), int(j), float(scores[i, j])) for i, j in enumerate(idx)]
