"""Oxford RobotCar traversal writer for the loader tests (the SDK's published formats)."""

from __future__ import annotations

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
