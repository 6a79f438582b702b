"""Writers of tiny datasets in the exact published formats, for the loader tests (into tmp_path)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from slam.geometry import from_euler_zyx

# the real data beside the repo (REPO/../shared/data), or $SLAM_SHARED_DATA as in tests/conftest.py
SHARED = Path(os.environ.get("SLAM_SHARED_DATA", Path(__file__).resolve().parents[2].parent / "shared" / "data"))

# KITTI odometry sequences 04-12 calibration (as in kitti-snippet-1).
KITTI_P0 = np.array([[707.0912, 0, 601.8873, 0], [0, 707.0912, 183.1104, 0], [0, 0, 1, 0]])
KITTI_P1 = KITTI_P0.copy()
KITTI_P1[0, 3] = -379.8145
KITTI_P2 = KITTI_P0.copy()
KITTI_P2[:, 3] = [46.88783, 0.1178601, 0.006203223]
KITTI_P3 = KITTI_P0.copy()
KITTI_P3[:, 3] = [-333.4597, 1.930130, 0.003318282]
KITTI_TR = np.array([[-0.001857739, -0.9999659, -0.008039975, -0.004784029],
                     [-0.006481465, 0.008051860, -0.9999466, -0.07337429],
                     [0.9999773, -0.001805528, -0.006496203, -0.3339968]])


def shared(sub: str) -> Path:
    return SHARED / sub


def kitti_poses(n: int) -> np.ndarray:
    """(n, 4, 4): driving forward 1 m a frame along z while yawing slowly."""
    out = []
    for i in range(n):
        T = from_euler_zyx(0.0, 0.02 * i, 0.0, [0.1 * i, 0.0, 1.0 * i])
        out.append(T)
    return np.stack(out)


def _fmt(row: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in np.ravel(row))


def write_kitti(root: Path, n: int = 4, size: tuple[int, int] = (64, 24), times: bool = True, velodyne: bool = True,
                colour: bool = False, named_calib: bool = True, grey_dirs: tuple[str, str] = ("image_0", "image_1"),
                poses: str | None = "poses.txt") -> Path:
    """A KITTI odometry sequence folder with n frames; returns the folder."""
    root.mkdir(parents=True, exist_ok=True)
    w, h = size
    rng = np.random.default_rng(0)
    dirs = list(grey_dirs) + (["image_2", "image_3"] if colour else [])
    for d in dirs:
        (root / d).mkdir(exist_ok=True)
    for i in range(n):
        for d in grey_dirs:
            cv2.imwrite(str(root / d / f"{i:06d}.png"), rng.integers(0, 255, (h, w), dtype=np.uint8))
        if colour:
            for d in ("image_2", "image_3"):
                cv2.imwrite(str(root / d / f"{i:06d}.png"), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
    mats = [("P0", KITTI_P0), ("P1", KITTI_P1), ("P2", KITTI_P2), ("P3", KITTI_P3), ("Tr", KITTI_TR)]
    lines = [(f"{k}: " if named_calib else "") + _fmt(M) for k, M in mats]
    (root / "calib.txt").write_text("\n".join(lines) + "\n")
    if times:
        (root / "times.txt").write_text("".join(f"{0.103 * i:.6e}\n" for i in range(n)))
    if poses is not None:
        p = root / poses
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("".join(_fmt(T[:3]) + "\n" for T in kitti_poses(n)))
    if velodyne:
        (root / "velodyne").mkdir(exist_ok=True)
        for i in range(n):
            scan = np.array([[10.0 + i, 1.0, -1.5, 0.3], [5.0, -2.0, 0.5, 0.9]], dtype=np.float32)
            scan.tofile(root / "velodyne" / f"{i:06d}.bin")
    return root


# ---------------------------------------------------------------- 7-Scenes


def sevenscenes_pose(num: int) -> np.ndarray:
    return from_euler_zyx(0.01 * num, 0.0, 0.05 * num, [0.01 * num, 0.2, -0.1])


def write_sevenscenes(root: Path, numbers=(0, 2, 4), intrinsics: bool = True, colour_ext: str = "png") -> Path:
    """Frames frame-NNNNNN.{color.png,depth.png,pose.txt}; depth = 1000 + 10 * number mm with a
    65535 (invalid) pixel at (0, 0) and a 0 pixel at (0, 1)."""
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    for num in numbers:
        stem = root / f"frame-{num:06d}"
        cv2.imwrite(f"{stem}.color.{colour_ext}", rng.integers(0, 255, (480, 640, 3), dtype=np.uint8))
        d = np.full((480, 640), 1000 + 10 * num, np.uint16)
        d[0, 0] = 65535
        d[0, 1] = 0
        cv2.imwrite(f"{stem}.depth.png", d)
        np.savetxt(f"{stem}.pose.txt", sevenscenes_pose(num), fmt="%.18e")
    if intrinsics:
        np.savetxt(root / "camera-intrinsics.txt", np.array([[585.0, 0, 320], [0, 585, 240], [0, 0, 1]]), fmt="%.18e")
    return root


# ---------------------------------------------------------------- TUM RGB-D

TUM_T0 = 1305031102.175304


def write_tum(root: Path, n: int = 4, gt: bool = True, t0: float = TUM_T0) -> Path:
    """A TUM sequence: rgb at 30 Hz, depth 7 ms later except for the 2nd colour image (no depth),
    depth = 1.0 m + 0.1 m * index (5000 per metre), ground truth at 100 Hz (translation x = t - t0)."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rng = np.random.default_rng(2)
    bag = f"# file: '{root.name}.bag'\n"
    rgb_lines, depth_lines = [], []
    for k in range(n):
        t = t0 + k / 30.0
        name = f"{t:.6f}.png"
        cv2.imwrite(str(root / "rgb" / name), rng.integers(0, 255, (480, 640, 3), dtype=np.uint8))
        rgb_lines.append(f"{t:.6f} rgb/{name}\n")
        if k == 1:
            continue
        td = t + 0.007
        d = np.full((480, 640), int(round((1.0 + 0.1 * k) * 5000)), np.uint16)
        d[0, 0] = 0
        cv2.imwrite(str(root / "depth" / f"{td:.6f}.png"), d)
        depth_lines.append(f"{td:.6f} depth/{td:.6f}.png\n")
    (root / "rgb.txt").write_text("# color images\n" + bag + "# timestamp filename\n" + "".join(rgb_lines))
    (root / "depth.txt").write_text("# depth maps\n" + bag + "# timestamp filename\n" + "".join(depth_lines))
    if gt:
        rows = []
        for j in range(int(n / 30.0 * 100) + 3):
            t = t0 - 0.004 + j * 0.01
            rows.append(f"{t:.4f} {t - t0:.4f} 0.5 1.5 0.0 0.0 0.0 1.0\n")
        (root / "groundtruth.txt").write_text("# ground truth trajectory\n" + bag + "# timestamp tx ty tz qx qy qz qw\n"
                                              + "".join(rows))
    return root


# ---------------------------------------------------------------- image folder


def write_folder(root: Path, n: int = 4, ext: str = "png", times: bool = False, poses: str | None = None,
                 gps: str | None = None, intrinsics: bool = False) -> Path:
    """Images img_0000.EXT ..., optional times.txt (0.5 s apart), poses.txt ('tum' | 'kitti'),
    gps.csv ('latlon' | 'xy'), intrinsics.txt."""
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    for k in range(n):
        cv2.imwrite(str(root / f"img_{k:04d}.{ext}"), rng.integers(0, 255, (30, 40, 3), dtype=np.uint8))
    t = 0.5 * np.arange(n) if times else np.arange(n, dtype=float)
    if times:
        (root / "times.txt").write_text("".join(f"{v:.3f}\n" for v in t))
    if poses == "kitti":
        (root / "poses.txt").write_text("".join(f"1 0 0 {k} 0 1 0 0 0 0 1 0\n" for k in range(n)))
    elif poses == "tum":
        (root / "poses.txt").write_text("# t tx ty tz qx qy qz qw\n" + "".join(
            f"{v + 0.01:.3f} {2.0 * k} 0 0 0 0 0 1\n" for k, v in enumerate(t)))
    if gps == "latlon":
        (root / "gps.csv").write_text("timestamp,lat,lon,alt\n" + "".join(
            f"{v},{51.75 + 0.0001 * k:.7f},-1.25,100\n" for k, v in enumerate(t)))
    elif gps == "xy":
        (root / "gps.csv").write_text("timestamp,x,y\n" + "".join(f"{v},{3.0 * k},{-1.0 * k}\n" for k, v in enumerate(t)))
    if intrinsics:
        (root / "intrinsics.txt").write_text("50 51 20 15\n")
    return root
