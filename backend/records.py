"""Book-keeping values of the pose graph: a factor with what it is, a session's trajectory."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FactorRecord:
    """One factor and what it is. ``plain``: the same factor without a robust kernel (for GNC)."""

    kind: str  # prior | odometry | place | place_position | gps | attitude | anchor_link
    factor: object
    plain: object
    waits_on: frozenset[int]  # pending sessions that must be anchored before it enters iSAM2
    place_index: int | None = None
    inserted: bool = False
    rejected: bool = False


@dataclass
class SessionTrajectory:
    """indices: node indices in order; poses: (N, 4, 4) map-frame poses. Unpacks as (indices, poses)."""

    indices: list[int]
    poses: np.ndarray

    def __iter__(self):
        return iter((self.indices, self.poses))
