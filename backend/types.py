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
    kernel_param: the kernel's scale on the *whitened* residual norm. A true 6-dof residual has a
      norm of about sqrt(6) = 2.4, so Cauchy/DCS at 1.0 already down-weight good matches (measured:
      a localization session ends 0.64 m off with Cauchy 1.0 against 0.19 m with 3.0); 3.0 is the
      default for Cauchy and Huber. DCS's parameter is Phi on the squared residual: use ~10 (on
      KITTI 00 with 30 % false loops Phi 3 drifted to 10.9 m ATE, Phi 10 gave 1.7 m). The weight
      is evaluated at the current estimate, so after a long drift a true match can still look like
      an outlier: GNC-batch in that case (PoseGraph.optimize_batch("gnc")).
    """

    i: NodeKey
    j: NodeKey
    T_i_j: np.ndarray | None = None
    information: np.ndarray = field(default_factory=lambda: np.eye(6))
    position_sigma_m: float = 5.0
    kernel: RobustKernel = RobustKernel.cauchy
    kernel_param: float = 3.0
    score: float = 0.0


@dataclass
class GpsMeasurement:
    """An absolute position (3,) in the map frame with sigma (3,) metres."""

    key: NodeKey
    position: np.ndarray
    sigma: np.ndarray
    kernel: RobustKernel = RobustKernel.huber


@dataclass
class PoseGraphParams:
    """Settings of :class:`backend.graph.PoseGraph` (numpy/stdlib only, so the slam config can build it).

    relinearize_threshold / relinearize_skip: iSAM2 relinearization (threshold on the delta norm,
      checked every relinearize_skip updates). On KITTI 00 (2271 poses, 287 loops) 0.05 / 10 runs
      2x faster than 0.01 / 1 at the same ATE.
    weak_rot_sigma_rad / weak_trans_sigma_m: the factor used for an odometry step whose information is
      all zeros (ok=False): it keeps the chain connected but carries (almost) no confidence.
    fixed_sigma: sigma (rad and m) of a "fixed" prior, a very strong prior rather than a constant.
    fixed_map: every session-0 (map) node gets a fixed prior at its initial value, so localization
      sessions are solved against a rigid map.
    auto_gauge_prior: if session 0 has no prior when the graph is first solved, its first node gets a
      fixed prior (no GPS) or a weak one (gauge_sigma, with GPS), so the problem is well posed.
    place_gating: "none" or "chi2": a verified place constraint between two already-solved nodes is
      inserted only if its Mahalanobis distance (measurement + marginal relative covariance) passes
      the chi2 quantile ``gating_probability`` with 6 degrees of freedom.
    anchor_min_votes: verified place constraints that must agree on T_map_session (within
      anchor_vote_trans_m / anchor_vote_rot_deg) before a localization session is joined to the map;
      None: no voting, the caller joins sessions with ``anchor_session`` (one owner of the decision).
    anchor_min_gps / anchor_gps_spread_m / anchor_gps_max_rms_m: a pending session with GPS fixes is
      also joined by a rigid (Umeyama) fit of its odometry positions to them, once it has that many
      fixes, not all on one line (RMS distance of the fixes' odometry positions from their best-fit
      line >= spread_m), fitting with an RMS residual <= max_rms_m.
    """

    relinearize_threshold: float = 0.05
    relinearize_skip: int = 10
    factorization: str = "CHOLESKY"
    weak_rot_sigma_rad: float = 1.0
    weak_trans_sigma_m: float = 100.0
    fixed_sigma: float = 1e-6
    fixed_map: bool = False
    auto_gauge_prior: bool = True
    gauge_sigma: float = 10.0
    place_gating: str = "none"
    gating_probability: float = 0.999
    anchor_min_votes: int | None = 2
    anchor_vote_trans_m: float = 2.0
    anchor_vote_rot_deg: float = 10.0
    anchor_min_gps: int = 3
    anchor_gps_spread_m: float = 1.5
    anchor_gps_max_rms_m: float = 5.0
    batch_max_iterations: int = 100


@dataclass
class UpdateStats:
    """One iSAM2 update: wall time, factors/variables added, error before/after (when computed)."""

    seconds: float
    new_factors: int
    new_variables: int
    relinearized: int
    iterations: int
    rejected_constraints: int = 0


@dataclass
class BatchStats:
    """A batch optimisation: method, error of the whole graph before/after, iterations, wall time.

    outliers: indices (into :meth:`PoseGraph.place_constraints`) of the place constraints that GNC
    gave a weight below 0.5 (empty for LM).
    """

    method: str
    initial_error: float
    final_error: float
    iterations: int
    seconds: float
    outliers: list[int] = field(default_factory=list)
