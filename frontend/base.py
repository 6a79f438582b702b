"""Public types of the frontend: the OdometrySource protocol, OdometryStep, camera and stereo rig."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera, optionally with radial-tangential distortion (OpenCV's k1 k2 p1 p2 [k3]).

    K: (3, 3) float64 intrinsics; width, height in pixels.
    """

    K: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def distorted(self) -> bool:
        return bool(np.any(np.abs(np.asarray(self.dist)) > 0))

    @staticmethod
    def from_params(fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> "CameraModel":
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return CameraModel(K, int(width), int(height))

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pinhole projection (no distortion) of (N, 3) camera-frame points to (N, 2) pixels."""
        p = np.asarray(points_cam, dtype=np.float64)
        uv = p[:, :2] / p[:, 2:3]
        return uv * [self.fx, self.fy] + [self.cx, self.cy]


@dataclass(frozen=True)
class StereoRig:
    """Cameras of one platform and their extrinsics.

    left: the reference camera (the body/odometry frame is the left camera frame).
    right: optional second camera of a rectified stereo pair.
    T_left_right: (4, 4) pose of the right camera in the left frame (for a rectified rig a pure
    translation of +baseline along x).
    T_body_left: (4, 4) pose of the left camera in the vehicle body frame (identity if unknown).
    depth_scale: depth image units per metre (1000 for 16-bit millimetres), when depth exists.
    depth_registered: whether the depth image is registered to the left (colour) camera, a fact of
      the dataset (TUM, the generated town: yes; 7-Scenes: no, its depth camera is a few pixels off).
    """

    left: CameraModel
    right: CameraModel | None = None
    T_left_right: np.ndarray = field(default_factory=lambda: np.eye(4))
    T_body_left: np.ndarray = field(default_factory=lambda: np.eye(4))
    depth_scale: float = 1.0
    rectified: bool = True
    depth_registered: bool = True

    @property
    def baseline(self) -> float:
        return float(np.linalg.norm(self.T_left_right[:3, 3]))

    @property
    def is_stereo(self) -> bool:
        return self.right is not None


@dataclass
class OdometryStep:
    """Motion since the previous frame.

    T_prev_curr: (4, 4) float64, the current frame's pose in the previous frame.
    information: (6, 6) float64 inverse covariance in the tangent order (rx, ry, rz, tx, ty, tz)
      (GTSAM's Pose3 order); all zeros when ``ok`` is False: the step carries no information.
    ok: False when tracking failed; T_prev_curr is then a guess (e.g. constant velocity) that a
      consumer must not trust.
    inliers: number of geometric inliers behind the estimate (0 if not applicable).
    keyframe: whether the source made this frame a keyframe.
    """

    T_prev_curr: np.ndarray
    information: np.ndarray
    ok: bool
    inliers: int = 0
    keyframe: bool = False
    message: str = ""

    @staticmethod
    def failed(guess: np.ndarray | None = None, message: str = "") -> "OdometryStep":
        return OdometryStep(np.eye(4) if guess is None else guess, np.zeros((6, 6)), False, 0, False, message)


@runtime_checkable
class OdometrySource(Protocol):
    """Turns frames into relative motion. ``images`` maps sensor names (left, right, rgb, depth) to
    arrays; ``points`` is an (N, 3) cloud in the sensor frame for LiDAR/depth sources."""

    name: str

    def step(
        self, timestamp: float, images: Mapping[str, np.ndarray], points: np.ndarray | None = None
    ) -> OdometryStep: ...

    def reset(self) -> None: ...


def information_from_sigmas(rot_sigma_rad: float, trans_sigma_m: float) -> np.ndarray:
    """A diagonal 6x6 information matrix in (rx, ry, rz, tx, ty, tz) order."""
    return np.diag([1.0 / rot_sigma_rad**2] * 3 + [1.0 / trans_sigma_m**2] * 3)


@runtime_checkable
class OfflineOdometrySource(OdometrySource, Protocol):
    """A source that needs the whole sequence (e.g. SfM). ``step`` buffers the frame and returns a
    not-ok placeholder; ``finish()`` then returns the final OdometryStep of every buffered frame,
    in order. Consumers (slam.odometry_run) check ``offline`` and use finish()'s steps instead."""

    offline: bool

    def finish(self) -> list[OdometryStep]: ...
