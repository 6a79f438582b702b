"""Synthetic pose graphs for the backend tests (numpy only; imported by the test modules)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

ODO_INFO = np.diag([1e4] * 3 + [1e2] * 3)  # 0.01 rad, 0.1 m
LOOP_INFO = np.diag([1e4] * 3 + [1e2] * 3)


def make_pose(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(rotvec, dtype=float)).as_matrix()
    T[:3, 3] = t
    return T


def relative(Ta: np.ndarray, Tb: np.ndarray) -> np.ndarray:
    return np.linalg.inv(Ta) @ Tb


def square(side_m: float = 10.0, per_side: int = 5) -> np.ndarray:
    """(4 * per_side, 4, 4) poses around a square, heading along each side."""
    corners = [np.array([0.0, 0, 0]), np.array([side_m, 0, 0]), np.array([side_m, side_m, 0]), np.array([0.0, side_m, 0])]
    out = []
    for side in range(4):
        yaw = side * np.pi / 2
        d = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        for k in range(per_side):
            out.append(make_pose([0, 0, yaw], corners[side] + d * side_m * k / per_side))
    return np.array(out)


def noisy(T: np.ndarray, rng: np.random.Generator, rot_sigma: float, trans_sigma: float) -> np.ndarray:
    return T @ make_pose(rng.normal(0, rot_sigma, 3), rng.normal(0, trans_sigma, 3))


def max_err(P: np.ndarray, Q: np.ndarray) -> float:
    return float(np.abs(np.asarray(P) - np.asarray(Q)).max())


def pos_err(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(P)[:, :3, 3] - np.asarray(Q)[:, :3, 3], axis=1)
