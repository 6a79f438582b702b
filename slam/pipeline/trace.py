"""The products of a localization loop in one type: evaluation (``results``), outputs
(``outputs``) and the viewer are pure functions of a ``LoopTrace`` and the map."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


# the loop keeps every frame's score row (for the score-matrix plot) up to this many scores (80 MB)
SCORE_ROWS_MAX = 20_000_000


def stacked_rows(rows: list) -> np.ndarray | None:
    """(M, N) float32 of the frames' score rows, or None unless every frame has one."""
    if not rows or any(r is None for r in rows):
        return None
    return np.stack(rows).astype(np.float32, copy=False)


@dataclass
class LoopTrace:
    """Per-frame products of the loop: (M,) arrays / lists, M the frames processed."""

    timestamps: np.ndarray
    online: np.ndarray  # (M, 4, 4) online map-frame pose, NaN while lost
    claimed: np.ndarray  # (M,) bool: the system claimed to be localized
    local: np.ndarray  # (M, 4, 4) odometry chain
    records: list  # outputs.PlaceMatchRecord of every frame with a match
    sigma: np.ndarray  # (M,) marginal position sigma of the online pose (inf while lost)
    state: list  # (M,) (state, backend session) per frame
    seconds: float
    odometry_ok: np.ndarray  # (M,) bool: the source's own verdict on each step (frame 0: True)
    fused: np.ndarray  # (M, 4, 4) smoothed map-frame poses after the last update (NaN: never anchored)
    descriptors: np.ndarray  # (M, D) the query's descriptors, as the recognizer saw them
    positions: np.ndarray | None  # (M, 2) position input of the recognizer (None: it uses none)
    stats: dict[str, Any] = field(default_factory=dict)  # relocalizations, losses, accepted, ... events
    stage_seconds: dict[str, Any] = field(default_factory=dict)  # the loop's StageClock
    overlapped_seconds: dict[str, Any] = field(default_factory=dict)  # work beside the loop (prefetch thread)
    stopped: dict[str, Any] | None = None  # {frame, error} when the loop could not go on (frames before it kept)
    score_rows: np.ndarray | None = None  # (M, N) every place's score per frame, as the loop's recognizer gave them

    def odometry_steps(self) -> np.ndarray:
        """(M, 4, 4) T_{k-1}_k of the odometry chain (identity at frame 0)."""
        rel = np.empty_like(self.local)
        rel[0] = np.eye(4)
        rel[1:] = np.linalg.inv(self.local[:-1]) @ self.local[1:]
        return rel


@dataclass
class FrameOutcome:
    """What the loop decided for one frame."""

    index: int
    state: Any  # track.State
    session: int
    match: Any  # loop_closure.base.PlaceMatch | None
    record: Any  # outputs.PlaceMatchRecord | None
    pose: np.ndarray | None  # online map-frame pose (None while lost)
    claimed: bool = False  # the system claims to be localized (tracking and confident)
    sigma_m: float = float("inf")  # marginal position sigma of the online pose
    sigma_deg: float = float("inf")  # marginal heading sigma of the online pose


@dataclass
class Decision:
    """What became of one match (or of the map-tracking try of a frame without one)."""

    accepted: bool = False
    verified: bool = False
    reason: str = ""
    relocalized: str | None = None  # how, when this match joined the session to the map


@dataclass
class PolicyStats:
    accepted: int = 0  # constraints added (or agreeing appearance matches counted as evidence)
    verified: int = 0
    rejected: int = 0  # tracking matches the estimate contradicted
    map_tracked: int = 0  # verified constraints on the map place nearest to the estimate
    verified_alternatives: int = 0  # lost: next-best places that verified where the top-1 did not
    relocalizations: int = 0
    refused_by_dead_reckoning: int = 0  # lost: anchors outside the dead-reckoned estimate's gate
    events: list[str] = field(default_factory=list)
