"""Odometry shipped with a dataset (RobotCar vo/vo.csv, or any trajectory file), looked up by time.

Constructed from arrays (``trajectory_timestamps`` (N,), ``trajectory_poses`` (N, 4, 4)
T_world_sensor: poses of the left camera, the frame every source reports its steps in; the
application turns steps into the body frame with the rig, so body poses given here would be
turned twice; a loader converts its own, e.g. RobotCar's vo.csv). Reading a file (``path=``, ``format=``) is done by the application
(slam.odometry_run, with slam.trajectory_io), since the frontend never imports slam.
Information model: per step  sigma_t = trans_sigma_m + relative_sigma * |t|  and
sigma_r = rot_sigma_deg, a calibrated constant for the provider (defaults: 2 cm + 1 %, 0.1 deg).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from frontend.base import OdometryStep, StereoRig, information_from_sigmas
from frontend.geometry_utils import inverse_pose
from frontend.interpolation import PoseInterpolator


class DatasetOdometry:
    """Params: trajectory_timestamps, trajectory_poses, max_gap_s (1.0), rot_sigma_deg (0.1),
    trans_sigma_m (0.02), relative_sigma (0.01)."""

    name = "dataset"

    def __init__(self, rig: StereoRig | None = None, trajectory_timestamps: np.ndarray | None = None,
                 trajectory_poses: np.ndarray | None = None, max_gap_s: float = 1.0, rot_sigma_deg: float = 0.1,
                 trans_sigma_m: float = 0.02, relative_sigma: float = 0.01) -> None:
        if trajectory_timestamps is None or trajectory_poses is None:
            raise ValueError("dataset odometry needs trajectory_timestamps and trajectory_poses "
                             "(the application reads them from the dataset or a trajectory file)")
        self.lookup = PoseInterpolator(trajectory_timestamps, trajectory_poses, max_gap_s)
        self.rot_sigma = np.radians(rot_sigma_deg)
        self.trans_sigma_m, self.relative_sigma = trans_sigma_m, relative_sigma
        self.reset()

    def reset(self) -> None:
        self._T_prev: np.ndarray | None = None
        self._started = False

    def step(self, timestamp: float, images: Mapping[str, np.ndarray] | None = None, points: np.ndarray | None = None) -> OdometryStep:
        T = self.lookup(timestamp)
        if T is None:
            self._T_prev = None
            return OdometryStep.failed(np.eye(4), f"no dataset odometry at t={timestamp:.3f} s")
        if self._T_prev is None:
            first = not self._started
            self._started, self._T_prev = True, T
            if first:
                return OdometryStep(np.eye(4), np.zeros((6, 6)), True, 0, True, "first pose")
            return OdometryStep.failed(np.eye(4), "dataset odometry resumed after a gap")
        rel = inverse_pose(self._T_prev) @ T
        self._T_prev = T
        sig_t = self.trans_sigma_m + self.relative_sigma * float(np.linalg.norm(rel[:3, 3]))
        return OdometryStep(rel, information_from_sigmas(self.rot_sigma, sig_t), True, 0, False, "")
