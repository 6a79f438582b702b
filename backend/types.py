"""What the pose graph takes: odometry edges, place constraints, GPS measurements (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class RobustKernel(str, Enum):
    none = "none"
    huber = "huber"
    cauchy = "cauchy"
    dcs = "dcs"


@dataclass(frozen=True)
class NodeKey:
    """A pose node: ``session`` (0 = the map, 1.. = localization sessions) and frame ``index``."""

    session: int
    index: int


@dataclass
class OdometryEdge:
    """T_i_j: pose of node j in node i; information (6, 6) in (rx, ry, rz, tx, ty, tz) order."""

    i: NodeKey
    j: NodeKey
    T_i_j: np.ndarray
    information: np.ndarray


@dataclass
class PlaceConstraint:
    """A place match between two nodes (often different sessions).

    T_i_j: relative pose from geometric verification, or None for an appearance-only match,
      which the graph turns into a weaker position-only factor with ``position_sigma_m``.
    information: (6, 6) for a verified match (ignored otherwise).
    score: the recognizer's confidence, kept for bookkeeping.
    """

    i: NodeKey
    j: NodeKey
    T_i_j: np.ndarray | None = None
    information: np.ndarray = field(default_factory=lambda: np.eye(6))
    position_sigma_m: float = 5.0
    kernel: RobustKernel = RobustKernel.cauchy
    kernel_param: float = 1.0
    score: float = 0.0


@dataclass
class GpsMeasurement:
    """An absolute position (3,) in the map frame with sigma (3,) metres."""

    key: NodeKey
    position: np.ndarray
    sigma: np.ndarray
    kernel: RobustKernel = RobustKernel.huber
