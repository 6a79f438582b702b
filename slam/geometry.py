"""SE(3) helpers on 4x4 float64 arrays, the Trajectory type and timestamp association.

Convention: ``T_a_b`` maps points from frame b into frame a (``p_a = T_a_b @ p_b``).
Quaternions are (x, y, z, w), scalar last, as in the TUM format.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from slam.errors import TrajectoryError


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Build a 4x4 pose from R (3, 3) and t (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of one pose (4, 4) or a stack (N, 4, 4), using R^T (exact for rigid motions)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def compose(*poses: np.ndarray) -> np.ndarray:
    """Left-to-right product T1 @ T2 @ ... (broadcasts over stacks)."""
    if not poses:
        return np.eye(4)
    out = np.asarray(poses[0], dtype=np.float64)
    for T in poses[1:]:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def relative(T_w_a: np.ndarray, T_w_b: np.ndarray) -> np.ndarray:
    """T_a_b = inv(T_w_a) @ T_w_b."""
    return inverse(T_w_a) @ T_w_b


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply T (4, 4) to points (N, 3)."""
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def from_quat(q_xyzw: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """Pose from a quaternion (x, y, z, w) (normalised here) and a translation; stacks allowed."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    R = Rotation.from_quat(q).as_matrix()
    t = np.zeros(q.shape[:-1] + (3,)) if t is None else np.asarray(t, dtype=np.float64)
    T = np.zeros(q.shape[:-1] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def to_quat(T: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) with w >= 0 of a pose (4, 4) or stack (N, 4, 4)."""
    q = Rotation.from_matrix(np.asarray(T)[..., :3, :3]).as_quat()
    return np.where(q[..., 3:4] < 0, -q, q)


def from_rotvec(rotvec: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """Pose from an axis-angle vector (3,) (radians) and a translation."""
    R = Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix()
    return make_pose(R, np.zeros(3) if t is None else t)


def to_rotvec(T: np.ndarray) -> np.ndarray:
    """Axis-angle vector (3,) of the rotation of T."""
    return Rotation.from_matrix(np.asarray(T)[:3, :3]).as_rotvec()


def from_euler_zyx(roll: float, pitch: float, yaw: float, t: np.ndarray | None = None) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (the aerospace / Oxford RobotCar SDK order)."""
    R = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    return make_pose(R, np.zeros(3) if t is None else t)


def rotation_angle(T: np.ndarray) -> np.ndarray:
    """Rotation angle in radians of a pose or stack, robust near 0 and pi."""
    R = np.asarray(T)[..., :3, :3]
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.arccos(cos)


def interpolate(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    """Pose at fraction ``alpha`` in [0, 1] between T0 and T1 (slerp rotation, lerp translation)."""
    rots = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
    R = Slerp([0.0, 1.0], rots)([float(alpha)]).as_matrix()[0]
    t = (1.0 - alpha) * T0[:3, 3] + alpha * T1[:3, 3]
    return make_pose(R, t)


def is_se3(T: np.ndarray, atol: float = 1e-6) -> bool:
    T = np.asarray(T)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (
        np.allclose(R @ R.T, np.eye(3), atol=atol)
        and abs(np.linalg.det(R) - 1.0) < atol
        and np.allclose(T[3], [0, 0, 0, 1], atol=atol)
    )


@dataclass
class Trajectory:
    """Timestamped poses T_world_body.

    timestamps: (N,) float64 seconds, strictly increasing
    poses: (N, 4, 4) float64
    """

    timestamps: np.ndarray
    poses: np.ndarray
    frame_ids: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(self.timestamps) != len(self.poses):
            raise TrajectoryError(
                f"trajectory has {len(self.timestamps)} timestamps but {len(self.poses)} poses"
            )
        if self.frame_ids is not None:
            self.frame_ids = np.asarray(self.frame_ids, dtype=np.int64).reshape(-1)

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) translations."""
        return self.poses[:, :3, 3]

    def subset(self, idx: np.ndarray | slice) -> "Trajectory":
        fid = None if self.frame_ids is None else self.frame_ids[idx]
        return Trajectory(self.timestamps[idx], self.poses[idx], fid)

    def transformed(self, T_new_old: np.ndarray) -> "Trajectory":
        """Express the trajectory in another world frame: T_new_body = T_new_old @ T_old_body."""
        return Trajectory(self.timestamps.copy(), T_new_old @ self.poses, self.frame_ids)

    def path_length(self) -> float:
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum()) if len(self) > 1 else 0.0

    def is_monotonic(self) -> bool:
        return bool(np.all(np.diff(self.timestamps) > 0))

    @staticmethod
    def from_relative(timestamps: np.ndarray, rel: np.ndarray, T_w_0: np.ndarray | None = None) -> "Trajectory":
        """Chain relative poses rel[k] = T_{k-1}_{k} (N-1, 4, 4) from T_w_0."""
        poses = [np.eye(4) if T_w_0 is None else np.asarray(T_w_0, dtype=np.float64)]
        for T in rel:
            poses.append(poses[-1] @ T)
        return Trajectory(timestamps, np.stack(poses))


@dataclass(frozen=True)
class Association:
    """Index pairs of matched timestamps: a[k] in the first trajectory, b[k] in the second."""

    a: np.ndarray
    b: np.ndarray

    def __len__(self) -> int:
        return len(self.a)


def associate(t_a: np.ndarray, t_b: np.ndarray, max_diff: float = 0.01, offset: float = 0.0) -> Association:
    """Match each timestamp of ``t_a`` to its nearest one in ``t_b`` within ``max_diff`` seconds.

    One-to-one: if several stamps of ``a`` pick the same stamp of ``b``, the closest wins.
    Both inputs must be sorted. Returns pairs in increasing order of ``a``.
    """
    t_a = np.asarray(t_a, dtype=np.float64)
    t_b = np.asarray(t_b, dtype=np.float64) + offset
    if len(t_a) == 0 or len(t_b) == 0:
        return Association(np.zeros(0, np.int64), np.zeros(0, np.int64))
    j = np.searchsorted(t_b, t_a)
    j0 = np.clip(j - 1, 0, len(t_b) - 1)
    j1 = np.clip(j, 0, len(t_b) - 1)
    pick = np.where(np.abs(t_b[j0] - t_a) <= np.abs(t_b[j1] - t_a), j0, j1)
    diff = np.abs(t_b[pick] - t_a)
    ok = diff <= max_diff
    ia = np.nonzero(ok)[0]
    ib = pick[ok]
    d = diff[ok]
    # keep the closest a for each b
    order = np.lexsort((d, ib))
    first = np.ones(len(order), bool)
    first[1:] = ib[order][1:] != ib[order][:-1]
    keep = np.sort(order[first])
    return Association(ia[keep].astype(np.int64), ib[keep].astype(np.int64))
