"""numpy <-> gtsam conversions, noise models and the factors the pose graph builds.

Tangent order everywhere is gtsam's Pose3 order (rx, ry, rz, tx, ty, tz), which is also the order of
the frontend's information matrices, so they pass straight into ``noiseModel.Gaussian.Information``.
"""

from __future__ import annotations

import numpy as np

from backend.types import RobustKernel


def check_pose(T: np.ndarray, what: str = "pose") -> np.ndarray:
    """A finite (4, 4) rigid transform, or ValueError. Plain arithmetic rather than np.allclose /
    det: this runs once per factor and np.allclose alone costs ~0.2 ms."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"{what}: expected a finite (4, 4) pose, got shape {T.shape}")
    R = T[:3, :3]
    if (
        np.abs(R @ R.T - _I3).max() > 1e-5
        or _det3(R) < 0
        or T[3, 0] != 0 or T[3, 1] != 0 or T[3, 2] != 0 or T[3, 3] != 1
    ):
        raise ValueError(f"{what}: not a rigid transform (rotation block not orthonormal, or last row not 0 0 0 1)")
    return T


_I3 = np.eye(3)


def _det3(R: np.ndarray) -> float:
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()  # scalar maths: np.cross / det are slow for 3x3
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def to_pose3(T: np.ndarray, what: str = "pose"):
    import gtsam

    T = check_pose(T, what)
    return gtsam.Pose3(gtsam.Rot3(T[:3, :3]), T[:3, 3].copy())


def from_pose3(p) -> np.ndarray:
    return np.asarray(p.matrix(), dtype=np.float64)


def check_information(info: np.ndarray, what: str = "information") -> np.ndarray:
    """Validate a (6, 6) information matrix: finite, symmetric, positive semi-definite."""
    return _validated(info, what)[0]


def _validated(info: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    info = np.asarray(info, dtype=np.float64)
    if info.shape != (6, 6) or not np.isfinite(info).all():
        raise ValueError(f"{what}: expected a finite (6, 6) matrix, got shape {info.shape}")
    scale = max(1.0, float(np.abs(info).max()))
    if np.abs(info - info.T).max() > 1e-9 * scale:
        raise ValueError(f"{what}: not symmetric")
    info = 0.5 * (info + info.T)
    ev = np.linalg.eigvalsh(info)
    if ev[0] < -1e-9 * scale:
        raise ValueError(f"{what}: not positive semi-definite (smallest eigenvalue {ev[0]:.3g})")
    return info, ev


def sigmas_information(rot_sigma: float, trans_sigma: float) -> np.ndarray:
    """Diagonal (6, 6) information for isotropic rotation (rad) and translation (m) sigmas."""
    return np.diag([rot_sigma**-2] * 3 + [trans_sigma**-2] * 3)


def effective_information(info: np.ndarray, weak_info: np.ndarray | None = None, what: str = "information") -> np.ndarray:
    """The information a factor is built with: ``info`` validated, and where it is singular (a
    degenerate direction) with ``weak_info`` added, so the factor stays well posed without
    inventing confidence. The chi2 gate uses the same matrix (``gating.mahalanobis2``)."""
    info, ev = _validated(info, what)
    if weak_info is not None and ev[0] <= 1e-12 * max(ev[-1], 1e-300):
        info = info + weak_info
    return info


def gaussian(info: np.ndarray, weak_info: np.ndarray | None = None, what: str = "information"):
    """Gaussian noise from a validated information matrix (``effective_information``)."""
    import gtsam

    return gtsam.noiseModel.Gaussian.Information(effective_information(info, weak_info, what))


def robust(base, kernel: RobustKernel | str, param: float):
    """Wrap ``base`` in an m-estimator; kernel 'none' returns ``base`` unchanged."""
    import gtsam

    kernel = RobustKernel(kernel)
    if kernel is RobustKernel.none:
        return base
    if param <= 0:
        raise ValueError(f"robust kernel {kernel.value}: parameter must be > 0, got {param}")
    m = gtsam.noiseModel.mEstimator
    est = {RobustKernel.huber: m.Huber, RobustKernel.cauchy: m.Cauchy, RobustKernel.dcs: m.DCS}[kernel].Create(param)
    return gtsam.noiseModel.Robust.Create(est, base)


def position_between_factor(key_i: int, key_j: int, noise):
    """Position-only factor: error = t_j - t_i (map frame, (3,)), rotations untouched.

    Hand-written (a gtsam.CustomFactor) because gtsam's Python API has no Pose3 translation-only
    between factor; a BetweenFactorPose3 with a huge rotation sigma would still couple rotation into
    the translation error through Pose3's log map. With gtsam's Pose3 retraction a right
    perturbation (w, v) moves the translation by R v, so d t / d xi = [0, R].
    """
    import gtsam

    def error(factor, values, H):
        Ti = values.atPose3(factor.keys()[0])
        Tj = values.atPose3(factor.keys()[1])
        if H is not None:
            Hi = np.zeros((3, 6))
            Hj = np.zeros((3, 6))
            Hi[:, 3:] = -Ti.rotation().matrix()
            Hj[:, 3:] = Tj.rotation().matrix()
            H[0] = Hi
            H[1] = Hj
        return np.asarray(Tj.translation() - Ti.translation())

    return gtsam.CustomFactor(noise, [key_i, key_j], error)


def relative_covariance(T_i: np.ndarray, T_j: np.ndarray, joint: np.ndarray) -> np.ndarray:
    """Covariance (6, 6) of T_i^-1 T_j from the (12, 12) joint marginal of (i, j) (right perturbations).

    d(T_i^-1 T_j) = -Ad(T_j^-1 T_i) xi_i + xi_j.
    """
    import gtsam

    T_ji = np.linalg.inv(T_j) @ T_i
    A = np.hstack([-to_pose3(T_ji).AdjointMap(), np.eye(6)])
    return A @ joint @ A.T


def between_residual(T_i: np.ndarray, T_j: np.ndarray, T_i_j: np.ndarray) -> np.ndarray:
    """Residual (6,) Logmap(T_i_j^-1 T_i^-1 T_j) of a between measurement at the given poses."""
    import gtsam

    E = np.linalg.inv(T_i_j) @ np.linalg.inv(T_i) @ T_j
    return np.asarray(gtsam.Pose3.Logmap(to_pose3(E)))
