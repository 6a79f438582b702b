"""Pose look-up by timestamp in a trajectory (SLERP rotation, linear translation)."""

from __future__ import annotations

import numpy as np


class PoseInterpolator:
    """timestamps: (N,) increasing seconds; poses: (N, 4, 4) T_world_body."""

    def __init__(self, timestamps: np.ndarray, poses: np.ndarray, max_gap_s: float = 1.0) -> None:
        from scipy.spatial.transform import Rotation, Slerp

        t = np.asarray(timestamps, np.float64).ravel()
        P = np.asarray(poses, np.float64).reshape(-1, 4, 4)
        if len(t) != len(P) or len(t) < 2:
            raise ValueError(f"need >= 2 timestamps with one pose each, got {len(t)} timestamps and {len(P)} poses")
        if np.any(np.diff(t) <= 0):
            raise ValueError("trajectory timestamps must be strictly increasing")
        self.t, self.P, self.max_gap_s = t, P, max_gap_s
        self._slerp = Slerp(t, Rotation.from_matrix(P[:, :3, :3]))

    def __call__(self, t: float) -> np.ndarray | None:
        """T_world_body at ``t``, or None outside the trajectory or inside a gap longer than max_gap_s."""
        if t < self.t[0] - 1e-6 or t > self.t[-1] + 1e-6:
            return None
        t = float(np.clip(t, self.t[0], self.t[-1]))
        j = int(np.clip(np.searchsorted(self.t, t), 1, len(self.t) - 1))
        if self.t[j] - self.t[j - 1] > self.max_gap_s and min(t - self.t[j - 1], self.t[j] - t) > 1e-6:
            return None
        a = (t - self.t[j - 1]) / (self.t[j] - self.t[j - 1])
        T = np.eye(4)
        T[:3, :3] = self._slerp([t]).as_matrix()[0]
        T[:3, 3] = (1 - a) * self.P[j - 1, :3, 3] + a * self.P[j, :3, 3]
        return T
