"""Direct readers of the shared raw test data (tests only; the real loaders live in slam.datasets)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from frontend.base import CameraModel, StereoRig

DATA = Path(os.environ.get("SLAM_SHARED_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
KITTI = DATA / "kitti-snippet-1"
SEVEN = DATA / "7scenes-redkitchen"


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared test data not found: {path}")
    return path


def kitti_rig(root: Path = KITTI) -> StereoRig:
    rows = [np.array(l.split()[-12:], float).reshape(3, 4) for l in (root / "calib.txt").read_text().splitlines() if l.strip()]
    P0, P1 = rows[0], rows[1]
    K = P0[:3, :3]
    b = -P1[0, 3] / P1[0, 0]
    import cv2

    h, w = cv2.imread(str(next(iter(sorted((root / "image_l").glob("*.png"))))), cv2.IMREAD_GRAYSCALE).shape
    T = np.eye(4)
    T[0, 3] = b
    cam = CameraModel(K, w, h)
    return StereoRig(cam, cam, T_left_right=T)


def kitti_frames(root: Path = KITTI, step: int = 1, limit: int | None = None):
    """[(timestamp, {'left', 'right'})] at 10 Hz, and (N, 4, 4) GT poses of the same frames."""
    import cv2

    names = sorted(p.name for p in (root / "image_l").glob("*.png"))[::step][:limit]
    gt_all = np.loadtxt(root / "poses.txt").reshape(-1, 3, 4)
    idx = [int(Path(n).stem) for n in names]
    frames = [(i * 0.1, {"left": cv2.imread(str(root / "image_l" / n), cv2.IMREAD_GRAYSCALE),
                         "right": cv2.imread(str(root / "image_r" / n), cv2.IMREAD_GRAYSCALE)}) for i, n in zip(idx, names)]
    gt = np.tile(np.eye(4), (len(idx), 1, 1))
    gt[:, :3, :] = gt_all[idx]
    return frames, gt


def seven_rig(root: Path = SEVEN) -> StereoRig:
    K = np.loadtxt(root / "camera-intrinsics.txt")
    return StereoRig(CameraModel(K, 640, 480), depth_scale=1000.0, depth_registered=False)  # a fact of 7-Scenes


def seven_frames(root: Path = SEVEN, step: int = 1, limit: int | None = None):
    """[(timestamp, {'rgb', 'depth'})] (every stored frame is every 2nd at 30 Hz) and (N, 4, 4) GT."""
    import cv2

    stems = sorted(p.name[: -len(".color.jpg")] for p in root.glob("frame-*.color.jpg"))[::step][:limit]
    frames, gt = [], []
    for s in stems:
        n = int(s.split("-")[1])
        d = cv2.imread(str(root / f"{s}.depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float32)
        d[d >= 65535] = 0
        frames.append((n / 30.0, {"rgb": cv2.imread(str(root / f"{s}.color.jpg")), "depth": d / 1000.0}))
        T = np.loadtxt(root / f"{s}.pose.txt")
        U, _, Vt = np.linalg.svd(T[:3, :3])  # the stored rotations are not exactly orthonormal
        T[:3, :3] = U @ Vt
        gt.append(T)
    return frames, np.stack(gt)


def chain(steps) -> np.ndarray:
    """(N, 4, 4) absolute poses from OdometryStep.T_prev_curr of each frame (first = identity)."""
    T = np.eye(4)
    out = []
    for s in steps:
        T = T @ s.T_prev_curr
        out.append(T.copy())
    return np.stack(out)


def ate(est: np.ndarray, gt: np.ndarray, sim3: bool = False) -> float:
    from slam.evaluation.trajectory import evaluate_trajectory
    from slam.geometry import Trajectory

    t = np.arange(len(est), dtype=float)
    r = evaluate_trajectory(Trajectory(t, est), Trajectory(t, gt), "sim3" if sim3 else "se3")
    return r.metrics.ate_rmse_m
