"""Oxford RobotCar traversal (SDK layout): Bumblebee stereo, INS ground truth, GPS, the dataset's VO.

Frames: ``left``/``right`` (and ``centre`` when asked) are (960, 1280, 3) BGR uint8, demosaiced from
the raw GBRG PNGs, undistorted with the SDK's LUT when ``<sdk>/models/*_distortion_lut.bin`` exists
(otherwise raw: ``undistorted=False``, with a warning). The rig is the wide pair: stereo_wide_left /
stereo_wide_right intrinsics, right camera at +0.24 m along x.

Frames of reference: the world is a local ENU frame (x east, y north, z up, metres) around the UTM
point ``utm_origin`` (northing, easting), shared by every traversal so that GPS fixes and ground
truth of different sessions agree. Ground truth is the left camera (optical axes: z forward, x right,
y down): T_world_cam = T_enu_ned @ T_ned_ins(t) @ inv(T_stereo_ins) @ G_camera_image(left), with
T_ned_ins from gps/ins.csv (interpolated to each image time) and T_stereo_ins from extrinsics/ins.txt.
Timestamps are seconds (the files hold microseconds).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

import numpy as np

from frontend.base import CameraModel, StereoRig
from slam.datasets.base import GpsFix
from slam.datasets.common import FileDataset, FrameRecord, poses_at, read_image, require_dir, require_file
from slam.datasets.robotcar import LAYOUT, sdk
from slam.errors import DatasetError
from slam.geometry import Trajectory, associate, inverse

log = logging.getLogger(__name__)

WIDTH, HEIGHT = 1280, 960
# Local ENU origin for every traversal (UTM zone 30U, central Oxford): a fixed constant rather than the
# first fix, so that sessions share one frame.
UTM_ORIGIN = (5735000.0, 620000.0)
T_ENU_NED = np.array([[0.0, 1, 0, 0], [1, 0, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]])
INS_MAX_GAP_S = 0.2  # INS logs at 50 Hz
GPS_MATCH_S = 0.05  # a GPS fix is attached to the one frame within this time of it


class RobotCarDataset(FileDataset):
    """A RobotCar traversal. Extra attributes: models (name -> RobotCarCameraModel), T_stereo_ins,
    undistorted (bool), sdk_root (Path), utm_origin (northing, easting)."""

    def __init__(self, root: Path, name: str, condition: str, on_bad_frame: str, cameras: Sequence[str],
                 sdk_root: Path | str | None, undistort: bool | None, utm_origin: tuple[float, float]) -> None:
        require_dir(root, LAYOUT, sdk.URL)
        for cam in cameras:
            if cam not in sdk.STEREO_MODELS:
                raise DatasetError(f"unknown RobotCar stereo camera {cam!r}: choose among left, centre, right")
        stereo = root / "stereo"
        for cam in cameras:
            if not (stereo / cam).is_dir():
                raise DatasetError(f"missing {stereo / cam}/ (RobotCar stereo images); expected layout: {LAYOUT}; "
                                   f"the dataset is published at {sdk.URL}")
        ts_path = require_file(root / "stereo.timestamps", "RobotCar stereo.timestamps", LAYOUT, sdk.URL)
        stamps_us, _ = sdk.read_stereo_timestamps(ts_path)
        self.root = root
        self.sdk_root = sdk.find_sdk_root(root, sdk_root)
        self.utm_origin = (float(utm_origin[0]), float(utm_origin[1]))
        models_dir = self.sdk_root / "models"
        use_lut = undistort is not False
        self.models = {c: sdk.read_camera_model(models_dir, sdk.STEREO_MODELS[c], (WIDTH, HEIGHT), use_lut)
                       for c in dict.fromkeys(("left", "right", *cameras))}
        have_lut = all(self.models[c].lut is not None for c in cameras)
        if undistort and not have_lut:
            missing = [sdk.STEREO_MODELS[c] + "_distortion_lut.bin" for c in cameras if self.models[c].lut is None]
            raise DatasetError(f"undistort=True but {models_dir} lacks {', '.join(missing)} (from {sdk.SDK_URL})")
        self.undistorted = have_lut
        if not have_lut:
            log.warning("%s: no distortion look-up tables in %s: images are NOT undistorted (undistorted=False); "
                        "the pinhole intrinsics are then only approximate", root, models_dir)
        self.T_stereo_ins = sdk.read_extrinsics(self.sdk_root / "extrinsics", "ins")
        T_stereo_stereo = sdk.read_extrinsics(self.sdk_root / "extrinsics", "stereo")
        self._G = {c: T_stereo_stereo @ m.G_camera_image for c, m in self.models.items()}  # T_stereo_cam
        self.cameras = tuple(cameras)
        records = [FrameRecord(k, t * 1e-6, {c: stereo / c / f"{t}.png" for c in cameras}, {"us": int(t)})
                   for k, t in enumerate(stamps_us.tolist())]
        rig = self._rig()
        gt_poses = self._ground_truth(np.array([r.timestamp for r in records]))
        self._gps = self._read_gps()
        self._gps_by_us: dict[int, GpsFix] = {}
        if self._gps:
            pairs = associate(np.array([g.timestamp for g in self._gps]), stamps_us * 1e-6, GPS_MATCH_S)
            for a, b in zip(pairs.a, pairs.b):
                self._gps_by_us[int(stamps_us[b])] = self._gps[a]
        super().__init__(name, condition, records, rig, on_bad_frame, gt_poses)

    # ---------------------------------------------------------------- calibration
    def _camera(self, c: str) -> CameraModel:
        m = self.models[c]
        return CameraModel.from_params(m.fx, m.fy, m.cx, m.cy, WIDTH, HEIGHT)

    def _rig(self) -> StereoRig:
        T_lr = inverse(self._G["left"]) @ self._G["right"]
        T_body_left = self._G["left"]  # body = the SDK's stereo/vehicle frame (x forward, y right, z down)
        return StereoRig(self._camera("left"), self._camera("right"), T_lr, T_body_left, 1.0, self.undistorted)

    def camera_model(self, camera: str) -> CameraModel:
        """Intrinsics of one stereo camera (left, centre, right)."""
        return self._camera(camera)

    def T_stereo_camera(self, camera: str) -> np.ndarray:
        """(4, 4) pose of a camera's optical frame in the stereo (vehicle) frame."""
        return self._G[camera].copy()

    def T_enu_ned(self) -> np.ndarray:
        """The local world frame (ENU around utm_origin) from the UTM NED coordinates of ins.csv."""
        T = np.eye(4)
        T[:3, 3] = -T_ENU_NED[:3, :3] @ np.array([self.utm_origin[0], self.utm_origin[1], 0.0])
        return T @ T_ENU_NED

    def _ground_truth(self, t_frames: np.ndarray) -> list[np.ndarray | None] | None:
        path = self.root / "gps" / "ins.csv"
        if not path.is_file():
            log.info("%s: no gps/ins.csv, no ground truth", self.root)
            return None
        ins = sdk.read_ins(path)
        if len(ins.timestamps_us) == 0:
            return None
        traj = Trajectory(ins.timestamps_us * 1e-6, ins.poses)
        T_ins_left = inverse(self.T_stereo_ins) @ self._G["left"]
        W = self.T_enu_ned()
        return [None if T is None else W @ T @ T_ins_left for T in poses_at(traj, t_frames, INS_MAX_GAP_S)]

    def _read_gps(self) -> list[GpsFix]:
        path = self.root / "gps" / "gps.csv"
        if not path.is_file():
            return []
        g = sdk.read_gps(path)
        enu = np.c_[g.ned[:, 1] - self.utm_origin[1], g.ned[:, 0] - self.utm_origin[0], -g.ned[:, 2]]
        # sigmas are given for latitude (north), longitude (east), altitude (up): reorder to E, N, U
        sig = g.sigma[:, [1, 0, 2]]
        return [GpsFix(t * 1e-6, enu[i], sig[i], (float(g.latlon[i, 0]), float(g.latlon[i, 1])))
                for i, t in enumerate(g.timestamps_us.tolist())]

    def gps_track(self) -> list[GpsFix]:
        return list(self._gps)

    def vo_trajectory(self, frame: str = "camera") -> Trajectory:
        """The dataset's own stereo VO (vo/vo.csv) chained into absolute poses, seconds.

        frame="camera": poses of the left camera (optical axes) in its first pose, T_cam0_cam(t) =
        inv(G) @ T_vo0_stereo(t) @ G; frame="stereo": T_vo0_stereo(t) as the SDK builds it.
        Its timestamps are those of the stereo images VO was run on (a subset of ``timestamps``).
        """
        path = require_file(self.root / "vo" / "vo.csv", "RobotCar visual odometry vo/vo.csv", LAYOUT, sdk.URL)
        traj = sdk.read_vo(path)
        if frame == "stereo":
            return traj
        if frame != "camera":
            raise DatasetError(f"vo_trajectory(frame=...) must be 'camera' or 'stereo', got {frame!r}")
        G = self._G["left"]
        return Trajectory(traj.timestamps, inverse(G) @ traj.poses @ G)

    # ---------------------------------------------------------------- frames
    def _load_images(self, rec: FrameRecord) -> dict[str, np.ndarray]:
        import cv2

        out = {}
        for cam, path in rec.files.items():
            bgr = sdk.demosaic_gbrg(read_image(path, "unchanged"), path)
            lut = self.models[cam].lut
            if lut is not None:
                bgr = cv2.remap(bgr, lut[0], lut[1], cv2.INTER_LINEAR)
            out[cam] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)  # a Frame's colour images are RGB
        return out

    def _gps_of(self, rec: FrameRecord) -> GpsFix | None:
        return self._gps_by_us.get(rec.extra["us"])

    @property
    def sensors(self) -> tuple[str, ...]:
        return self.cameras
