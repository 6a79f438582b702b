"""Small SE(3) helpers for the frontend (the wing must not import slam.geometry)."""

from __future__ import annotations

import numpy as np


def pose_from_rt(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, np.float64).ravel()
    return T


def inverse_pose(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    R = T[:3, :3]
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


def adjoint(T: np.ndarray) -> np.ndarray:
    """(6, 6) adjoint of T in (rot, trans) tangent order: Exp(Ad(T) xi) = T Exp(xi) T^-1."""
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, 3:] = R
    A[3:, :3] = tx @ R
    return A


def transform_information(info: np.ndarray, T_new_old: np.ndarray) -> np.ndarray:
    """Information of the conjugated pose T_new_old X T_new_old^-1 given that of X (right perturbation)."""
    A = adjoint(T_new_old)
    Ai = np.linalg.inv(A)
    return Ai.T @ info @ Ai


def left_to_right_information(info_left: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Information of T for a perturbation on the right (T exp(xi), this package's and GTSAM's
    convention) from one on the left (exp(xi) T, e.g. Open3D's RGB-D odometry): xi_left =
    Ad(T) xi_right, so I_right = Ad(T)^T I_left Ad(T)."""
    return transform_information(info_left, inverse_pose(T))


def rotation_angle_deg(T: np.ndarray) -> float:
    c = (np.trace(T[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
