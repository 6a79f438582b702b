"""Chi2 gating of a place constraint against the current estimate (a consistency check before
insertion): the residual is compared with the measurement covariance plus the *marginal relative*
covariance of the two nodes, which grows with the odometry drift between them, so a true loop after
a long drift still passes while a match to a far-away place does not."""

from __future__ import annotations

import numpy as np

from backend import factors as F
from backend.types import PlaceConstraint


def joint_covariance(isam, ki: int, kj: int) -> np.ndarray:
    """(12, 12) joint marginal covariance of (ki, kj) from iSAM2, blocks in (i, j) order."""
    jm = isam.jointMarginalCovariance([ki, kj])
    out = np.empty((12, 12))
    for a, ka in enumerate((ki, kj)):
        for b, kb in enumerate((ki, kj)):
            out[6 * a : 6 * a + 6, 6 * b : 6 * b + 6] = jm.at(ka, kb)
    return out


def mahalanobis2(isam, ki: int, kj: int, T_i: np.ndarray, T_j: np.ndarray, c: PlaceConstraint,
                 weak_info: np.ndarray | None = None) -> tuple[float, int]:
    """Squared Mahalanobis distance of constraint ``c`` at the current poses, and its degrees of
    freedom. The measurement's covariance is the one its factor gets (``weak_info`` added where
    its information is singular): a direction the match does not measure is not gated as exact."""
    joint = joint_covariance(isam, ki, kj)
    if c.T_i_j is not None:
        r = F.between_residual(T_i, T_j, c.T_i_j)
        info = F.effective_information(np.asarray(c.information, dtype=np.float64), weak_info, "place constraint information")
        S = F.relative_covariance(T_i, T_j, joint) + np.linalg.pinv(info)
        return float(r @ np.linalg.solve(S, r)), 6
    # position-only: r = t_j - t_i in the map frame, d r = [0, -R_i, 0, R_j] xi
    r = T_j[:3, 3] - T_i[:3, 3]
    J = np.zeros((3, 12))
    J[:, 3:6] = -T_i[:3, :3]
    J[:, 9:12] = T_j[:3, :3]
    S = J @ joint @ J.T + np.eye(3) * c.position_sigma_m**2
    return float(r @ np.linalg.solve(S, r)), 3


def passes_gate(graph, c: PlaceConstraint) -> bool:
    """True if ``c`` is consistent with ``graph``'s current estimate (or cannot be tested yet)."""
    from scipy.stats import chi2

    from backend.keys import node_key

    ki, kj = node_key(c.i), node_key(c.j)
    if (ki not in graph._in_isam or kj not in graph._in_isam) and graph._queue:
        graph._flush()  # usually j is the frame just added: solve it first so it has a marginal
    if ki not in graph._in_isam or kj not in graph._in_isam:
        return True  # a node without any factor yet: nothing to gate against
    d2, dof = mahalanobis2(graph._isam, ki, kj, graph.pose(c.i), graph.pose(c.j), c, graph._weak_info)
    return d2 <= chi2.ppf(graph.params.gating_probability, dof)
