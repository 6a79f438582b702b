"""The estimate a lost session still has: the last pose, carried on by the odometry.

A session that is lost because its estimate grew too unsure (a long stretch without a match, an
odometry gap, a marginal sigma over ``loss.above_sigma_m``) still knows roughly where it is: the
last tracked pose, moved by the odometry chain since, with an uncertainty that grows by the
odometry's own covariance. A relocalization far outside that uncertainty is a wrong place (the
Nordland session relocalized 97 km from where its GPS odometry said it was, and tracked there for
39 frames); ``MatchPolicy`` refuses such anchors, as tracking gates a match against the prediction.
A loss by contradicting matches leaves no such estimate: there the estimate itself was wrong.

The uncertainty is the planar (x, y, heading) covariance of the standard EKF prediction over the
chain's steps (the graph's own odometry information, with the same floor). Hand-written because
it is a dozen lines of Jacobians on data the session already holds; a second GTSAM graph per
loss would compute the same marginal at much more cost.
"""

from __future__ import annotations

import numpy as np


class DeadReckoning:
    """The map-frame estimate of a lost session's frames, from the last tracked pose.

    k0: the last tracked frame; T_map_k0: its pose; cov_k0: its (6, 6) marginal covariance (GTSAM
    order: body rotation, then body translation); local_k0: its chain pose T_chain_k0; axes: the
    map's ground-plane axes; up_world: the map's up (unit 3-vector).
    """

    def __init__(self, k0: int, T_map_k0: np.ndarray, cov_k0: np.ndarray, local_k0: np.ndarray,
                 axes: tuple[int, int], up_world: np.ndarray) -> None:
        self.k0, self.axes = int(k0), tuple(axes)
        self.up = np.asarray(up_world, np.float64)
        # T_map_chain of the lost stretch: the chain, moved so that frame k0 sits at its estimate
        self.T_map_chain = np.asarray(T_map_k0, np.float64) @ np.linalg.inv(np.asarray(local_k0, np.float64))
        self.k, self.R = self.k0, np.asarray(T_map_k0, np.float64)[:3, :3]  # the latest frame, its rotation
        self.P = np.zeros((3, 3))  # planar (a, b, heading) covariance
        self.P[:2, :2], self.P[2, 2] = self._planar(self.R, np.asarray(cov_k0, np.float64))
        self.refusals = 0  # anchors refused against this estimate

    def _planar(self, R: np.ndarray, cov6: np.ndarray) -> tuple[np.ndarray, float]:
        """A body-frame (rotation, translation) covariance as the map plane's position block and
        the variance of the heading (rotation about the map's up)."""
        a, b = self.axes
        Pt = (R @ cov6[3:, 3:] @ R.T)[np.ix_([a, b], [a, b])]
        u = R.T @ self.up  # the map's up in the body frame
        return Pt, float(u @ cov6[:3, :3] @ u)

    def step(self, k: int, T_step: np.ndarray, information: np.ndarray) -> None:
        """Frame k after the body-frame step ``T_step`` from frame k-1 with its (6, 6) information."""
        if k != self.k + 1:
            raise ValueError(f"dead reckoning at frame {self.k}: the next step is frame {self.k + 1}, got {k}")
        a, b = self.axes
        cov = np.linalg.inv(np.asarray(information, np.float64))
        w = (self.R @ np.asarray(T_step, np.float64)[:3, 3])[[a, b]]  # the step in the map plane
        F = np.eye(3)
        F[0, 2], F[1, 2] = -w[1], w[0]  # a heading error turns the step
        Q = np.zeros((3, 3))
        Q[:2, :2], Q[2, 2] = self._planar(self.R, cov)
        self.P = F @ self.P @ F.T + Q
        self.R = self.R @ np.asarray(T_step, np.float64)[:3, :3]
        self.k = k

    def pose(self, local_k: np.ndarray) -> np.ndarray:
        """The estimate of a frame of chain pose ``local_k`` (T_chain_k)."""
        return self.T_map_chain @ local_k

    @property
    def sigma_m(self) -> float:
        """Largest planar position sigma (m) at the latest frame."""
        return float(np.sqrt(max(np.linalg.eigvalsh(self.P[:2, :2]).max(), 0.0)))

    def offset_m(self, T_map_k: np.ndarray, local_k: np.ndarray) -> float:
        """Planar distance (m) between a pose of frame k and this estimate of it."""
        a, b = self.axes
        return float(np.linalg.norm((T_map_k[:3, 3] - self.pose(local_k)[:3, 3])[[a, b]]))
