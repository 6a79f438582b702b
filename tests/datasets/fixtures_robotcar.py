"""Oxford RobotCar traversal writer for the loader tests (the SDK's published formats)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

# ---------------------------------------------------------------- Oxford RobotCar


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def sdk_pose(x, y, z, roll, pitch, yaw) -> np.ndarray:
    """The SDK's build_se3_transform written out: R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)
    T[:3, 3] = [x, y, z]
    return T


_G_LEFT = "0.000000 -0.000000 1.000000 0.000000\n1.000000 0.000000 -0.000000 0.000000\n" \
          "0.000000 1.000000 0.000000 0.000000\n0.000000 0.000000 0.000000 1.000000\n"
ROBOTCAR_MODELS = {
    "stereo_wide_left": "983.044006 983.044006 643.646973 493.378998\n" + _G_LEFT,
    "stereo_wide_right": "983.044006 983.044006 643.646973 493.378998\n" + _G_LEFT.replace(
        "1.000000 0.000000 -0.000000 0.000000\n", "1.000000 0.000000 -0.000000 0.239983\n"),
    "stereo_narrow_left": "964.828979 964.828979 643.788025 484.407990\n" + _G_LEFT,
}
ROBOTCAR_EXTRINSICS = {"stereo": "0 0 0 0 0 0\n", "ins": "-1.7132 0.1181 1.1948 -0.0125 0.0400 0.0050\n"}
ROBOTCAR_T0_US = 1431978400000000


def write_robotcar_sdk(root: Path) -> Path:
    (root / "models").mkdir(parents=True)
    (root / "extrinsics").mkdir()
    for k, v in ROBOTCAR_MODELS.items():
        (root / "models" / f"{k}.txt").write_text(v)
    for k, v in ROBOTCAR_EXTRINSICS.items():
        (root / "extrinsics" / f"{k}.txt").write_text(v)
    return root


def bayer_gbrg(bgr: np.ndarray) -> np.ndarray:
    """Mosaic a BGR image as a GBRG sensor sees it: row 0 G B G B..., row 1 R G R G..."""
    h, w = bgr.shape[:2]
    raw = np.zeros((h, w), np.uint8)
    raw[0::2, 0::2] = bgr[0::2, 0::2, 1]  # G
    raw[0::2, 1::2] = bgr[0::2, 1::2, 0]  # B
    raw[1::2, 0::2] = bgr[1::2, 0::2, 2]  # R
    raw[1::2, 1::2] = bgr[1::2, 1::2, 1]  # G
    return raw


def robotcar_scene() -> np.ndarray:
    """(960, 1280, 3) BGR: top band red, middle green, bottom blue."""
    img = np.zeros((960, 1280, 3), np.uint8)
    img[:320, :, 2] = 200
    img[320:640, :, 1] = 200
    img[640:, :, 0] = 200
    return img


ROBOTCAR_VO_ROWS = [(0.9, 0.02, -0.01, 0.01, -0.02, 0.05), (1.1, -0.03, 0.02, -0.015, 0.03, 0.08)]
ROBOTCAR_INS_ROWS = [  # northing easting down roll pitch yaw, at 0 and 80 ms
    (5735100.0, 620200.0, -110.0, 0.02, -0.01, 1.2),
    (5735100.5, 620200.8, -110.1, 0.03, -0.02, 1.25),
]


def write_robotcar(root: Path, n: int = 3, cameras=("left", "right"), gps: bool = True, vo: bool = True,
                   sdk: bool = True) -> Path:
    """<root>/<traversal> in the SDK layout with n frames at 16 Hz (62.5 ms) and a sibling robotcar-sdk/."""
    trav = root / "2014-12-10-18-10-50"
    raw = bayer_gbrg(robotcar_scene())
    stamps = [ROBOTCAR_T0_US + k * 62500 for k in range(n)]
    for cam in cameras:
        d = trav / "stereo" / cam
        d.mkdir(parents=True)
        for t in stamps:
            cv2.imwrite(str(d / f"{t}.png"), raw)
    (trav / "stereo.timestamps").write_text("".join(f"{t} 1\n" for t in stamps))
    if gps:
        g = trav / "gps"
        g.mkdir()
        ins_head = ("timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
                    "velocity_north,velocity_east,velocity_down,roll,pitch,yaw\n")
        ins = []
        for k, (nn, ee, dd, r, p, y) in enumerate(ROBOTCAR_INS_ROWS):
            t = ROBOTCAR_T0_US + k * 80000
            ins.append(f"{t},INS_SOLUTION_GOOD,51.76,-1.26,{-dd},{nn},{ee},{dd},30U,0,0,0,{r},{p},{y}\n")
        (g / "ins.csv").write_text(ins_head + "".join(ins))
        gps_head = ("timestamp,num_satellites,latitude,longitude,altitude,latitude_sigma,longitude_sigma,"
                    "altitude_sigma,northing,easting,down,utm_zone\n")
        rows = [f"{ROBOTCAR_T0_US + 60000},9,51.7601,-1.2601,110.0,1.5,2.5,3.5,5735101.0,620201.0,-110.0,30U\n"]
        (g / "gps.csv").write_text(gps_head + "".join(rows))
    if vo:
        (trav / "vo").mkdir()
        rows = [f"{stamps[k + 1]},{stamps[k]}," + ",".join(map(str, v)) + "\n" for k, v in enumerate(ROBOTCAR_VO_ROWS)]
        (trav / "vo" / "vo.csv").write_text("source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw\n" + "".join(rows))
    if sdk:
        write_robotcar_sdk(root / "robotcar-sdk")
    return trav


# ---------------------------------------------------------------- a moving traversal pair


ROBOTCAR_DAY_T0_US = 1432044400000000  # 2015-05-19 (the day folder's date); night: ROBOTCAR_T0_US
# The town's ENU origin in UTM 30U (northing, easting): a few hundred metres from the loader's
# local origin, so the written northings / eastings look like Oxford's and the offset is tested.
TOWN_UTM = (5735100.0, 620200.0)
INS_PERIOD_US = 50000  # 20 Hz INS rows (the loader interpolates across at most 0.2 s)
# The SDK models' K is for 1280x960; rendering at a quarter of that and upsampling keeps the
# projection exact (cv2.resize maps pixel centres as the K scaling below does) at 1/16 the cost.
RENDER_DOWNSCALE = 4


@dataclass
class MovingTraversal:
    """One written traversal: its folder, the frame timestamps (N,) int64 microseconds and the
    ground truth the loader must reproduce, T_world_leftcam (N, 4, 4) in the loader's local ENU
    frame (metres around the loader's UTM origin)."""

    path: Path
    timestamps_us: np.ndarray
    gt: np.ndarray
    condition: str


def _ned_from_local_enu(utm_origin: tuple[float, float]) -> np.ndarray:
    """(4, 4) UTM NED (northing, easting, down) from the loader's local ENU frame."""
    T = np.eye(4)
    T[:3, :3] = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]
    T[:3, 3] = [utm_origin[0], utm_origin[1], 0.0]
    return T


def _xyzrpy(T: np.ndarray) -> np.ndarray:
    """(N, 6) x y z roll pitch yaw of (N, 4, 4) poses, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    from scipy.spatial.transform import Rotation

    ypr = Rotation.from_matrix(T[:, :3, :3]).as_euler("ZYX")
    return np.c_[T[:, :3, 3], ypr[:, 2], ypr[:, 1], ypr[:, 0]]


def _level_poses(t: np.ndarray, t_frames: np.ndarray, poses: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Level camera poses at times t (s) between the frames: position and heading linear."""
    from slam.datasets.synthetic.traversal import level_camera_pose

    xyz = np.stack([np.interp(t, t_frames, poses[:, i, 3]) for i in range(3)], axis=1)
    a = np.interp(t, t_frames, np.unwrap(yaw))
    return np.stack([level_camera_pose(x, y, z, aa) for (x, y, z), aa in zip(xyz, a)])


def _render_pair(town, k: int, K_low: np.ndarray, rays, pano, baseline: float) -> dict[str, np.ndarray]:
    """Left and right (960, 1280) uint8 grey views of the town at frame k under its condition."""
    from slam.datasets.synthetic import conditions as cond
    from slam.datasets.synthetic.dataset import MAX_RANGE
    from slam.datasets.synthetic.render import render_view
    from slam.datasets.synthetic.traversal import condition_id

    T_left = town.path.poses[k]
    yaw = float(town.path.yaw[k])
    T_lr = np.eye(4)
    T_lr[0, 3] = baseline
    out = {}
    for cam, T in (("left", T_left), ("right", T_left @ T_lr)):
        vb = render_view(town.world, T[:3, 3], yaw, rays, MAX_RANGE)
        info = cond.ViewInfo(T[:3, 3].copy(), yaw, rays.dirs(yaw)[0], rays.slopes)
        rng = np.random.default_rng([town.seed, 30, condition_id(town.condition), k, cam == "right"])
        img = cond.apply_condition(town.condition, vb, info, K_low, town.world, pano, rng)
        out[cam] = cv2.resize(img, (1280, 960), interpolation=cv2.INTER_LINEAR)
    return out


@dataclass(frozen=True)
class VoDrift:
    """How the written vo/vo.csv departs from the true steps: a scale error, a heading bias per
    metre driven (the slow curl of stereo VO) and white noise per step (relative to its length for
    translation; radians for rotation)."""

    scale: float = 1.02
    yaw_per_m: float = 5e-4
    trans_white: float = 0.02
    rot_white: float = 5e-4


def write_vo(trav: Path, stamps_us: np.ndarray, T_world_stereo: np.ndarray, drift: VoDrift, seed: int) -> Path:
    """vo/vo.csv from true vehicle poses (N, 4, 4): row k is the step from frame k to k + 1 in
    the SDK's convention, T(row) = inv(T_destination) @ T_source (destination = the earlier frame)."""
    rng = np.random.default_rng([seed, 7])
    v = _xyzrpy(np.linalg.inv(T_world_stereo[:-1]) @ T_world_stereo[1:])
    step = np.linalg.norm(v[:, :3], axis=1, keepdims=True)
    v[:, :3] = v[:, :3] * drift.scale + rng.normal(0, 1, (len(v), 3)) * drift.trans_white * step
    v[:, 3:] += rng.normal(0, drift.rot_white, (len(v), 3))
    v[:, 5] += drift.yaw_per_m * step[:, 0]  # yaw about the vehicle's z (down)
    (trav / "vo").mkdir(exist_ok=True)
    rows = [f"{stamps_us[k + 1]},{stamps_us[k]}," + ",".join(f"{x:.9f}" for x in r) + "\n" for k, r in enumerate(v)]
    path = trav / "vo" / "vo.csv"
    path.write_text("source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw\n" + "".join(rows))
    return path


def _sdk_calibration() -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """K (3, 3) and G_camera_image (4, 4) of stereo_wide_left, the baseline (m) and T_stereo_ins,
    read from the fixture's own SDK texts (not through the loader under test)."""
    left = np.array(ROBOTCAR_MODELS["stereo_wide_left"].split(), dtype=np.float64)
    right = np.array(ROBOTCAR_MODELS["stereo_wide_right"].split(), dtype=np.float64)
    fx, fy, cx, cy = left[:4]
    G_left, G_right = left[4:].reshape(4, 4), right[4:].reshape(4, 4)
    baseline = float(np.linalg.norm(G_right[:3, 3] - G_left[:3, 3]))
    T_stereo_ins = sdk_pose(*map(float, ROBOTCAR_EXTRINSICS["ins"].split()))
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), G_left, baseline, T_stereo_ins


def _write_traversal(trav: Path, town, t0_us: int, offset: np.ndarray, vo_drift: VoDrift, seed: int) -> MovingTraversal:
    """Render and write one traversal of ``town`` (a SyntheticDataset), its ENU shifted by
    ``offset`` (3,) into the loader's local ENU frame."""
    from slam.datasets.robotcar.dataset import UTM_ORIGIN
    from slam.datasets.synthetic import conditions as cond
    from slam.datasets.synthetic.render import CameraRays

    K, G_left, baseline, T_stereo_ins = _sdk_calibration()
    gt = town.path.poses.copy()
    gt[:, :3, 3] += offset
    dt_us = int(round(1e6 * float(town.path.timestamps[1] - town.path.timestamps[0])))
    stamps = t0_us + dt_us * np.arange(len(town), dtype=np.int64)
    # 1. stereo/{left,right}/<t>.png: raw GBRG; a grey scene's mosaic is the grey image itself
    s = RENDER_DOWNSCALE
    K_low = K.copy()
    K_low[:2, :2] /= s
    K_low[:2, 2] = (K[:2, 2] + 0.5) / s - 0.5
    rays = CameraRays.from_K(K_low, 1280 // s, 960 // s)
    pano = cond.sky_panorama(town.seed, town.condition)
    for cam in ("left", "right"):
        (trav / "stereo" / cam).mkdir(parents=True)
    for k, t in enumerate(stamps.tolist()):
        for cam, img in _render_pair(town, k, K_low, rays, pano, baseline).items():
            cv2.imwrite(str(trav / "stereo" / cam / f"{t}.png"), img)
    (trav / "stereo.timestamps").write_text("".join(f"{t} 1\n" for t in stamps.tolist()))
    # 2. gps/ins.csv at 20 Hz: T_ned_ins = T_ned_enu @ T_enu_leftcam @ inv(G_left) @ T_stereo_ins
    (trav / "gps").mkdir()
    t_ins = np.arange(stamps[0], stamps[-1] + 1, INS_PERIOD_US, dtype=np.int64)
    cams = _level_poses(t_ins * 1e-6, stamps * 1e-6, town.path.poses, town.path.yaw)
    cams[:, :3, 3] += offset
    T_ned_enu = _ned_from_local_enu(UTM_ORIGIN)
    ins = _xyzrpy(T_ned_enu @ cams @ np.linalg.inv(G_left) @ T_stereo_ins)
    head = ("timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
            "velocity_north,velocity_east,velocity_down,roll,pitch,yaw\n")
    rows = [f"{t},INS_SOLUTION_GOOD,51.76,-1.26,{-r[2]:.4f},{r[0]:.4f},{r[1]:.4f},{r[2]:.4f},30U,0,0,0,"
            f"{r[3]:.9f},{r[4]:.9f},{r[5]:.9f}\n" for t, r in zip(t_ins.tolist(), ins)]
    (trav / "gps" / "ins.csv").write_text(head + "".join(rows))
    # 3. gps/gps.csv: the town's noisy 1 Hz fixes (at frame times); sigmas (lat = north, lon = east)
    head = ("timestamp,num_satellites,latitude,longitude,altitude,latitude_sigma,longitude_sigma,"
            "altitude_sigma,northing,easting,down,utm_zone\n")
    rows = []
    for fix in town.gps_track():
        k = int(round(fix.timestamp / (dt_us * 1e-6)))
        p = fix.position + offset
        ned = T_ned_enu[:3, :3] @ p + T_ned_enu[:3, 3]
        rows.append(f"{stamps[k]},9,{fix.latlon[0]:.8f},{fix.latlon[1]:.8f},{p[2]:.3f},{fix.sigma[1]:.2f},"
                    f"{fix.sigma[0]:.2f},{fix.sigma[2]:.2f},{ned[0]:.3f},{ned[1]:.3f},{ned[2]:.3f},30U\n")
    (trav / "gps" / "gps.csv").write_text(head + "".join(rows))
    # 4. vo/vo.csv: the dataset's own odometry, drifting as VO does
    write_vo(trav, stamps, gt @ np.linalg.inv(G_left), vo_drift, seed)
    return MovingTraversal(trav, stamps, gt, town.condition)


def write_robotcar_moving(root: Path, day_frames: int = 150, night_margin_m: float = 10.0, seed: int = 0,
                          vo_drift: VoDrift = VoDrift()) -> dict[str, MovingTraversal]:
    """A moving RobotCar-format pair under ``root`` (the data root's ``robotcar/`` folder): the
    embedded town (slam.datasets.synthetic) driven by day (``2015-05-19-14-06-38``, ``day_frames``
    frames, from rest) and by night (``2014-12-10-18-10-50``: the town's night drive, which starts
    6-30 m further along, at another lane offset and speed, cut ``night_margin_m`` before the day's
    end so that every night frame has mapped places), plus ``robotcar-sdk/`` (models, extrinsics).

    Per traversal, in the SDK's formats: stereo/{left,right}/<t>.png (raw GBRG 1280x960, the wide
    pair's K, 0.24 m baseline), stereo.timestamps, gps/ins.csv (20 Hz, from the town's true
    trajectory: the loader's ground truth), gps/gps.csv (the town's noisy 1 Hz fixes), vo/vo.csv
    (the true steps, drifting as ``vo_drift`` says). Returns {"day": ..., "night": ...}.

    Frames keep the town's 4 Hz (up to 3 m apart at 12 m/s; RobotCar records 16 Hz): the stereo
    frontend loses track on such steps (38 % of the day's, 96 % of the night's), so sessions on
    this pair use the dataset's VO (``--odometry dataset``). ~20 s for 150 + 137 frames."""
    from slam.datasets.robotcar.dataset import UTM_ORIGIN
    from slam.datasets.synthetic import SyntheticDataset

    write_robotcar_sdk(root / "robotcar-sdk")
    day = SyntheticDataset("day", seed, frames=day_frames, lidar=False)
    s_end = float(day.path.s[-1]) - night_margin_m
    s0 = float(SyntheticDataset("night", seed, frames=1, lidar=False).path.s[0])
    night = SyntheticDataset("night", seed, length=s_end - s0, lidar=False)
    offset = np.array([TOWN_UTM[1] - UTM_ORIGIN[1], TOWN_UTM[0] - UTM_ORIGIN[0], 0.0])  # east, north, up
    return {"day": _write_traversal(root / "2015-05-19-14-06-38", day, ROBOTCAR_DAY_T0_US, offset, vo_drift, seed),
            "night": _write_traversal(root / "2014-12-10-18-10-50", night, ROBOTCAR_T0_US, offset, vo_drift, seed)}
