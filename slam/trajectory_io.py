"""Read and write trajectory files: TUM, KITTI (optional times file) and EuRoC ground-truth csv.

Every parse error names the file, the 1-based line and what was expected.
"""

from __future__ import annotations

import logging
from enum import Enum
from pathlib import Path

import numpy as np

from slam.errors import FileFormatError, TrajectoryError
from slam.fileio import atomic_write_text, parse_floats, text_lines
from slam.geometry import Trajectory, from_quat, to_quat

log = logging.getLogger(__name__)


class TrajectoryFormat(str, Enum):
    tum = "tum"
    kitti = "kitti"
    euroc = "euroc"


def _data_lines(path: Path):
    return text_lines(path, what="trajectory file")


def _check(path: Path, traj: Trajectory) -> Trajectory:
    """Timestamps must not go backwards. Exact duplicates (seen in real TUM mocap logs) keep the
    first pose, with a warning."""
    if len(traj) == 0:
        raise FileFormatError(path, "at least one pose, the file has none")
    d = np.diff(traj.timestamps)
    bad = np.nonzero(d < 0)[0]
    if len(bad):
        k = int(bad[0])
        raise FileFormatError(
            path,
            f"non-decreasing timestamps; pose {k + 2} has t={float(traj.timestamps[k + 1]):.6f} "
            f"after t={float(traj.timestamps[k]):.6f}",
        )
    dup = np.nonzero(d == 0)[0]
    if len(dup):
        log.warning("%s: %d duplicate timestamps, keeping the first pose of each", path, len(dup))
        keep = np.ones(len(traj), bool)
        keep[dup + 1] = False
        traj = traj.subset(keep)
    return traj


def read_tum(path: Path | str) -> Trajectory:
    """TUM: ``timestamp tx ty tz qx qy qz qw`` per line, ``#`` comments."""
    path = Path(path)
    rows = [parse_floats(path, n, line, 8, "timestamp tx ty tz qx qy qz qw") for n, line in _data_lines(path)]
    if not rows:
        raise FileFormatError(path, "at least one pose row 'timestamp tx ty tz qx qy qz qw', the file has none")
    a = np.stack(rows)
    q = a[:, 4:8]
    norms = np.linalg.norm(q, axis=1)
    if np.any(norms < 1e-9):
        raise FileFormatError(path, "non-zero quaternions (qx qy qz qw)")
    return _check(path, Trajectory(a[:, 0], from_quat(q / norms[:, None], a[:, 1:4])))


def read_kitti(path: Path | str, times: Path | str | None = None, rate_hz: float = 10.0) -> Trajectory:
    """KITTI: 12 numbers per line, the row-major 3x4 [R|t]. Timestamps from ``times`` or ``rate_hz``."""
    path = Path(path)
    rows = [parse_floats(path, n, line, 12, "row-major 3x4 pose matrix") for n, line in _data_lines(path)]
    if not rows:
        raise FileFormatError(path, "at least one pose row of 12 numbers, the file has none")
    a = np.stack(rows).reshape(-1, 3, 4)
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    poses[:, :3, :] = a
    if times is not None:
        times = Path(times)
        t = np.array([parse_floats(times, n, line, 1, "one timestamp in seconds")[0] for n, line in _data_lines(times)])
        if len(t) != len(poses):
            raise FileFormatError(times, f"{len(poses)} timestamps (one per pose of {path.name}), found {len(t)}")
    else:
        t = np.arange(len(poses), dtype=np.float64) / rate_hz
    return _check(path, Trajectory(t, poses))


_EUROC_HINT = "'timestamp[ns], p_x, p_y, p_z, q_w, q_x, q_y, q_z[, ...]' (EuRoC state_groundtruth_estimate0/data.csv)"


def read_euroc(path: Path | str) -> Trajectory:
    """EuRoC ground truth csv: ns timestamp, position, quaternion w-first, then optional columns."""
    path = Path(path)
    rows = []
    for n, line in _data_lines(path):
        parts = [p.strip() for p in line.split(",")]
        if len(parts) < 8:
            raise FileFormatError(path, f"at least 8 comma-separated columns {_EUROC_HINT}", n, line)
        try:
            vals = [float(p) for p in parts[:8]]
        except ValueError:
            raise FileFormatError(path, f"numbers in {_EUROC_HINT}", n, line) from None
        if not np.all(np.isfinite(vals)):
            raise FileFormatError(path, f"finite numbers in {_EUROC_HINT}", n, line)
        rows.append(vals)
    if not rows:
        raise FileFormatError(path, f"at least one row {_EUROC_HINT}, the file has none")
    a = np.array(rows)
    q_xyzw = a[:, [5, 6, 7, 4]]
    norms = np.linalg.norm(q_xyzw, axis=1)
    if np.any(norms < 1e-9):
        raise FileFormatError(path, "non-zero quaternions")
    return _check(path, Trajectory(a[:, 0] * 1e-9, from_quat(q_xyzw / norms[:, None], a[:, 1:4])))


def read_trajectory(path: Path | str, fmt: TrajectoryFormat | str, times: Path | str | None = None) -> Trajectory:
    fmt = TrajectoryFormat(fmt)
    if fmt is TrajectoryFormat.tum:
        return read_tum(path)
    if fmt is TrajectoryFormat.kitti:
        return read_kitti(path, times)
    return read_euroc(path)


def format_tum(traj: Trajectory) -> str:
    q = to_quat(traj.poses)
    t = traj.positions
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for k in range(len(traj)):
        lines.append(
            f"{traj.timestamps[k]:.9f} "
            + " ".join(f"{v:.9f}" for v in t[k])
            + " "
            + " ".join(f"{v:.9f}" for v in q[k])
        )
    return "\n".join(lines) + "\n"


def write_tum(path: Path | str, traj: Trajectory) -> Path:
    return atomic_write_text(path, format_tum(traj))


def write_kitti(path: Path | str, traj: Trajectory, times: Path | str | None = None) -> Path:
    """Write 12 numbers per pose; if ``times`` is given also the timestamps file."""
    rows = [" ".join(f"{v:.9e}" for v in T[:3, :].reshape(-1)) for T in traj.poses]
    atomic_write_text(path, "\n".join(rows) + "\n")
    if times is not None:
        atomic_write_text(times, "\n".join(f"{t:.9f}" for t in traj.timestamps) + "\n")
    return Path(path)


def write_euroc(path: Path | str, traj: Trajectory) -> Path:
    q = to_quat(traj.poses)
    lines = ["#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"]
    for k in range(len(traj)):
        p = traj.positions[k]
        lines.append(
            f"{int(round(traj.timestamps[k] * 1e9))},{p[0]:.9f},{p[1]:.9f},{p[2]:.9f},"
            f"{q[k, 3]:.9f},{q[k, 0]:.9f},{q[k, 1]:.9f},{q[k, 2]:.9f}"
        )
    return atomic_write_text(path, "\n".join(lines) + "\n")


def write_trajectory(path: Path | str, traj: Trajectory, fmt: TrajectoryFormat | str) -> Path:
    if len(traj) == 0:
        raise TrajectoryError(f"refusing to write an empty trajectory to {path}")
    fmt = TrajectoryFormat(fmt)
    if fmt is TrajectoryFormat.tum:
        return write_tum(path, traj)
    if fmt is TrajectoryFormat.kitti:
        return write_kitti(path, traj)
    return write_euroc(path, traj)
