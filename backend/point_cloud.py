"""The point-cloud map: voxel-downsampled fused scans, or TSDF fusion of depth images (open3d).

Clouds cross the boundary as :class:`PointCloudData` (numpy); open3d stays inside this module.
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


@dataclass
class PointCloudData:
    """points: (M, 3) float64 map-frame metres; colors: (M, 3) float64 in [0, 1] or None."""

    points: np.ndarray
    colors: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)


def _to_o3d(cloud: PointCloudData):
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.asarray(cloud.points, dtype=np.float64))
    if cloud.colors is not None:
        pc.colors = o3d.utility.Vector3dVector(np.asarray(cloud.colors, dtype=np.float64))
    return pc


def _from_o3d(pc) -> PointCloudData:
    colors = np.asarray(pc.colors).copy() if pc.has_colors() else None
    return PointCloudData(np.asarray(pc.points).copy(), colors)


def build_point_cloud(
    points_list: list[np.ndarray], poses: np.ndarray, voxel: float, colors_list: list[np.ndarray] | None = None
) -> PointCloudData:
    """Fuse per-keyframe clouds into one voxel-downsampled map cloud.

    points_list: K arrays (M_k, 3) in each keyframe's frame; poses: (K, 4, 4) T_map_keyframe;
    voxel: voxel edge in metres (> 0); colors_list: optional K arrays (M_k, 3) in [0, 1].
    """
    import open3d as o3d

    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if len(points_list) != len(poses):
        raise ValueError(f"build_point_cloud: {len(points_list)} clouds but {len(poses)} poses")
    if colors_list is not None and len(colors_list) != len(points_list):
        raise ValueError("build_point_cloud: colors_list must have one entry per cloud")
    if voxel <= 0:
        raise ValueError(f"build_point_cloud: voxel must be > 0, got {voxel}")
    pts, cols = [], []
    for k, (P, T) in enumerate(zip(points_list, poses)):
        P = np.asarray(P, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ValueError(f"build_point_cloud: cloud {k} has shape {P.shape}, expected (M, 3)")
        keep = np.isfinite(P).all(axis=1)  # e.g. invalid depth
        pts.append(P[keep] @ T[:3, :3].T + T[:3, 3])
        if colors_list is not None:
            C = np.asarray(colors_list[k], dtype=np.float64)
            if C.shape != P.shape:
                raise ValueError(f"build_point_cloud: colors {k} has shape {C.shape}, expected {P.shape}")
            cols.append(C[keep])
    if not pts or sum(len(p) for p in pts) == 0:
        return PointCloudData(np.zeros((0, 3)), None)
    cloud = PointCloudData(np.concatenate(pts), np.concatenate(cols) if cols else None)
    down = _to_o3d(cloud).voxel_down_sample(voxel)
    return _from_o3d(down)


def integrate_tsdf(
    depths: list[np.ndarray],
    K: np.ndarray,
    poses: np.ndarray,
    voxel: float = 0.02,
    depth_scale: float = 1.0,
    depth_max: float = 4.0,
    colors: list[np.ndarray] | None = None,
    weight_threshold: float = 0.5,
) -> PointCloudData:
    """TSDF-fuse depth images into a surface point cloud.

    depths: K images (h, w): float metres (depth_scale 1) or uint16 raw units (depth_scale 1000 for
    7-Scenes / 5000 for TUM), 0 = invalid; K: (3, 3) intrinsics; poses: (K, 4, 4) T_map_camera;
    colors: optional (h, w, 3) uint8 RGB. weight_threshold: a surface voxel needs an accumulated
    weight above this (each view adds 1; open3d compares strictly, so 0.5 = seen once).

    Uses open3d's tensor VoxelBlockGrid (hashed voxel blocks, the successor of the legacy
    ScalableTSDFVolume): the legacy class extracts an empty cloud in open3d 0.20 here (checked on a
    7-Scenes frame and a synthetic wall) while the block grid recovers the surface.
    """
    import open3d as o3d
    import open3d.core as o3c

    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if len(depths) != len(poses):
        raise ValueError(f"integrate_tsdf: {len(depths)} depth images but {len(poses)} poses")
    if colors is not None and len(colors) != len(depths):
        raise ValueError("integrate_tsdf: colors must have one image per depth image")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"integrate_tsdf: K must be (3, 3), got {K.shape}")
    names, dtypes, chans = ["tsdf", "weight"], [o3c.float32, o3c.float32], [1, 1]
    if colors is not None:
        names.append("color"), dtypes.append(o3c.float32), chans.append(3)
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=names, attr_dtypes=dtypes, attr_channels=chans, voxel_size=voxel, block_resolution=16, block_count=50000
    )
    intr = o3c.Tensor(K, o3c.float64)
    for k, (D, T) in enumerate(zip(depths, poses)):
        D = np.asarray(D)
        if D.ndim != 2:
            raise ValueError(f"integrate_tsdf: depth {k} has shape {D.shape}, expected (h, w)")
        D = np.ascontiguousarray(D if D.dtype == np.uint16 else D.astype(np.float32))
        depth = o3d.t.geometry.Image(o3c.Tensor(D))
        ext = o3c.Tensor(np.linalg.inv(T), o3c.float64)  # open3d wants T_camera_map
        blocks = grid.compute_unique_block_coordinates(depth, intr, ext, depth_scale, depth_max)
        if colors is None:
            grid.integrate(blocks, depth, intr, ext, depth_scale, depth_max)
        else:
            color = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(colors[k], dtype=np.float32) / 255.0))
            grid.integrate(blocks, depth, color, intr, intr, ext, depth_scale, depth_max)
    try:
        pc = grid.extract_point_cloud(weight_threshold=weight_threshold)
    except RuntimeError as exc:  # open3d raises instead of returning an empty cloud
        log.warning("TSDF fusion: no point cloud extracted (%s); the map cloud is empty", exc)
        return PointCloudData(np.zeros((0, 3)), None)
    pts = pc.point.positions.numpy().astype(np.float64)
    cols = pc.point.colors.numpy().astype(np.float64) if colors is not None and "colors" in pc.point else None
    return PointCloudData(pts, cols)


def write_ply(path: Path | str, cloud: PointCloudData) -> Path:
    """Write a binary .ply, atomically (temp file in the same folder, then os.replace)."""
    import open3d as o3d

    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".ply", dir=path.parent)
    os.close(fd)
    try:
        if not o3d.io.write_point_cloud(tmp, _to_o3d(cloud), write_ascii=False):
            raise OSError(f"open3d could not write {path}")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def read_ply(path: Path | str) -> PointCloudData:
    import open3d as o3d

    return _from_o3d(o3d.io.read_point_cloud(str(path), format="ply"))
