"""Frame -> wing inputs: what the frontend, loop_closure and backend each take from a dataset Frame.

The wings speak numpy and their own small dataclasses; this module is the only place where a
``slam.datasets.Frame`` is taken apart for them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from backend.types import GpsMeasurement, NodeKey, OdometryEdge, RobustKernel
from frontend.base import OdometryStep, StereoRig
from slam.datasets.base import Frame, GpsFix
from slam.geometry import inverse

# Image names a place descriptor may use, best first: the left (reference) camera of a stereo rig,
# then a colour camera, then whatever single image the dataset has.
PLACE_IMAGE_NAMES = ("left", "rgb", "image", "grey", "gray")


@dataclass(frozen=True)
class OdometryInput:
    """What ``OdometrySource.step`` takes: timestamp (s), images by name, optional (N, 3) points."""

    timestamp: float
    images: Mapping[str, np.ndarray]
    points: np.ndarray | None


def odometry_input(frame: Frame) -> OdometryInput:
    return OdometryInput(float(frame.timestamp), frame.images, frame.points)


def place_image_name(frame: Frame) -> str | None:
    """The image of ``frame`` that place recognition looks at (None when the frame has none)."""
    for name in PLACE_IMAGE_NAMES:
        if name in frame.images:
            return name
    for name, img in frame.images.items():
        if name != "depth" and img is not None:
            return name
    return None


def place_image(frame: Frame) -> np.ndarray:
    """(H, W) or (H, W, 3) uint8 image for the global descriptor."""
    name = place_image_name(frame)
    if name is None:
        from slam.errors import DatasetError

        raise DatasetError(f"frame {frame.index} has no image for place recognition (has: {sorted(frame.images)})")
    img = np.asarray(frame.images[name])
    if img.dtype != np.uint8:
        # float images in [0, 1] (or 16-bit) -> uint8, which is what descriptors take
        scale = 255.0 if img.dtype.kind == "f" and float(np.nanmax(img)) <= 1.0 else 255.0 / max(float(np.nanmax(img)), 1.0)
        img = np.clip(np.nan_to_num(img) * scale, 0, 255).astype(np.uint8)
    return img


def thumbnail(image: np.ndarray, width: int = 64) -> np.ndarray:
    """A small grey uint8 copy (for the map file and the report)."""
    import cv2

    img = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    h, w = img.shape[:2]
    if w <= width:
        return img.copy()
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


def step_in_body(step: OdometryStep, rig: StereoRig | None) -> np.ndarray:
    """The step's motion expressed in the body frame (sources report the left-camera frame).

    T_bprev_bcurr = T_body_left @ T_lprev_lcurr @ inv(T_body_left).
    """
    if rig is None or np.allclose(rig.T_body_left, np.eye(4)):
        return np.asarray(step.T_prev_curr, dtype=np.float64)
    return rig.T_body_left @ step.T_prev_curr @ inverse(rig.T_body_left)


def information_in_body(step: OdometryStep, rig: StereoRig | None) -> np.ndarray:
    """Information of the step after the change of frame (the frontend's adjoint transport)."""
    info = np.asarray(step.information, dtype=np.float64)
    if rig is None or np.allclose(rig.T_body_left, np.eye(4)) or not step.ok:
        return info
    from frontend.geometry_utils import transform_information

    return transform_information(info, rig.T_body_left)


def odometry_edge(session: int, k: int, step: OdometryStep, rig: StereoRig | None, fallback_info: np.ndarray) -> OdometryEdge:
    """Edge from node k-1 to node k. A failed step (ok False, zero information) gets
    ``fallback_info``: a weak constant-velocity guess keeps the chain connected without trusting it."""
    info = information_in_body(step, rig) if step.ok else fallback_info
    if not np.any(info):
        info = fallback_info
    return OdometryEdge(NodeKey(session, k - 1), NodeKey(session, k), step_in_body(step, rig), info)


def gps_measurement(session: int, k: int, fix: GpsFix, sigma_floor_m: float) -> GpsMeasurement:
    """A GPS fix as an absolute position of node k (sigma no smaller than ``sigma_floor_m``)."""
    sigma = np.maximum(np.asarray(fix.sigma, dtype=np.float64).reshape(3), sigma_floor_m)
    return GpsMeasurement(NodeKey(session, k), np.asarray(fix.position, dtype=np.float64).reshape(3), sigma, RobustKernel.huber)


def planar_positions(poses: np.ndarray, axes: tuple[int, int]) -> np.ndarray:
    """(N, 2) float32 ground-plane position of (N, 4, 4) poses along ``axes`` (from the map, chosen
    once by ``planar_axes`` so that windows and map agree)."""
    poses = np.asarray(poses)
    return poses[:, list(axes), 3].astype(np.float32)


def body_up(map_poses: np.ndarray, axes: tuple[int, int]) -> np.ndarray:
    """(3,) the map's up axis in the body frame (mean over the map's poses): the query's chain is
    of the same body (one source, one rig), so this is its up too."""
    up = np.zeros(3)
    up[3 - axes[0] - axes[1]] = 1.0
    u = np.einsum("nji,j->i", map_poses[:, :3, :3], up) if len(map_poses) else up
    return u / max(np.linalg.norm(u), 1e-12)


def rig_up(rig) -> np.ndarray:
    """(3,) the body's up direction when the camera is mounted level: the camera's -y (image rows
    grow downwards) through rig.T_body_left; the body's -y without a rig."""
    R = np.eye(3) if rig is None else np.asarray(rig.T_body_left, np.float64)[:3, :3]
    return R @ np.array([0.0, -1.0, 0.0])


def planar_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two axes spanning the ground plane: those of largest extent."""
    ext = np.ptp(np.asarray(positions), axis=0) if len(positions) else np.ones(3)
    a, b = sorted(int(i) for i in np.argsort(ext)[-2:])
    return a, b


def gps_by_frame(dataset, max_diff_s: float | None = None) -> dict[int, GpsFix]:
    """The dataset's GPS fixes keyed by the frame index they belong to (nearest timestamp within
    ``max_diff_s``, default half the median frame interval), without loading any image."""
    from slam.geometry import associate

    fixes = dataset.gps_track()
    if not fixes:
        return {}
    ts = np.asarray(dataset.timestamps, dtype=np.float64)
    if max_diff_s is None:
        max_diff_s = 0.5 * float(np.median(np.diff(ts))) if len(ts) > 1 else 0.05
    ft = np.array([f.timestamp for f in fixes], dtype=np.float64)
    order = np.argsort(ft, kind="stable")
    a = associate(ts, ft[order], max_diff=max_diff_s)
    return {int(i): fixes[int(order[j])] for i, j in zip(a.a, a.b)}


def per_frame_gt(dataset, frames: int | None = None) -> np.ndarray | None:
    """(N, 4, 4) ground truth T_world_body of each of the first ``frames`` frames (the frame the
    sessions estimate), NaN where the dataset's ground truth does not cover a frame (by
    ``gt.frame_ids`` when given, else by timestamp). The loaders give the left camera's pose: it is
    turned into the body's with the rig's T_body_left (RobotCar's camera is rotated 120 deg from
    its vehicle frame, EuRoC's from its IMU body; identity elsewhere)."""
    from slam.geometry import associate

    gt = dataset.gt
    if gt is None or len(gt) == 0:
        return None
    n = len(dataset) if frames is None else min(frames, len(dataset))
    out = np.full((n, 4, 4), np.nan)
    if gt.frame_ids is not None:
        ids = np.asarray(gt.frame_ids)
        ok = (ids >= 0) & (ids < n)
        out[ids[ok]] = gt.poses[ok]
    elif len(gt) == len(dataset):
        out = np.asarray(gt.poses[:n], dtype=np.float64).copy()
    else:
        ts = np.asarray(dataset.timestamps[:n], dtype=np.float64)
        dt = float(np.median(np.diff(ts))) if n > 1 else 0.05
        a = associate(ts, gt.timestamps, max_diff=0.5 * dt)
        out[a.a] = gt.poses[a.b]
    return body_from_camera(out, getattr(dataset, "rig", None))


def body_from_camera(T_world_left: np.ndarray, rig) -> np.ndarray:
    """T_world_body of (..., 4, 4) left-camera poses: T_world_left @ inv(rig.T_body_left)."""
    T_body_left = None if rig is None else getattr(rig, "T_body_left", None)
    if T_body_left is None or np.allclose(T_body_left, np.eye(4)):
        return T_world_left
    return T_world_left @ np.linalg.inv(np.asarray(T_body_left, dtype=np.float64))
