"""Oxford RobotCar loader on a generated traversal in the SDK's published format."""

from __future__ import annotations

import logging
import os
import subprocess
import sys

import numpy as np
import pytest

from slam.datasets import default_reference, open_sequence, sequences
from slam.datasets.common import BadFrameError
from slam.datasets.robotcar import open_robotcar
from slam.datasets.robotcar.sdk import demosaic_gbrg, read_camera_model, read_extrinsics
from slam.errors import DatasetError, DatasetNotFoundError, FileFormatError

from .fixtures import shared
from .fixtures_robotcar import (
    ROBOTCAR_INS_ROWS,
    ROBOTCAR_T0_US,
    ROBOTCAR_VO_ROWS,
    bayer_gbrg,
    robotcar_scene,
    sdk_pose,
    write_robotcar,
)

SDK = shared("robotcar-sdk")
G_LEFT = np.array([[0.0, 0, 1, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


@pytest.fixture(scope="module")
def trav(tmp_path_factory):
    return write_robotcar(tmp_path_factory.mktemp("rc"), n=3)


def test_demosaic_colours_of_a_known_mosaic():
    bgr = robotcar_scene()
    out = demosaic_gbrg(bayer_gbrg(bgr), "scene.png")
    # band centres, away from the edges the bilinear demosaic blurs
    np.testing.assert_array_equal(out[160, 640], [0, 0, 200])  # red stays red (B, G, R order)
    np.testing.assert_array_equal(out[480, 640], [0, 200, 0])
    np.testing.assert_array_equal(out[800, 640], [200, 0, 0])  # blue stays blue
    # a single red photosite (row 1, col 0 of the GBRG tile) lights the red channel only
    raw = np.zeros((8, 8), np.uint8)
    raw[1::2, 0::2] = 255
    px = demosaic_gbrg(raw, "r.png")[4, 4]
    assert px[2] == 255 and px[0] == 0


def test_frames_rig_and_colours(trav, caplog):
    with caplog.at_level(logging.WARNING):
        ds = open_robotcar(trav)
    assert "NOT undistorted" in caplog.text and not ds.undistorted and not ds.rig.rectified
    assert len(ds) == 3 and ds.name == "2014-12-10-18-10-50"
    np.testing.assert_allclose(ds.timestamps, (ROBOTCAR_T0_US + 62500 * np.arange(3)) * 1e-6)
    assert ds.rig.left.fx == pytest.approx(983.044006) and ds.rig.left.cy == pytest.approx(493.378998)
    np.testing.assert_allclose(ds.rig.T_left_right[:3, 3], [0.239983, 0, 0], atol=1e-12)
    np.testing.assert_allclose(ds.rig.T_left_right[:3, :3], np.eye(3), atol=1e-12)
    f = ds[1]
    left = f.images["left"]
    assert left.shape == (960, 1280, 3) and left.dtype == np.uint8
    # RGB, as every loader's colour frames: the top band is red, the bottom blue
    np.testing.assert_array_equal(left[100, 600], [200, 0, 0])
    np.testing.assert_array_equal(f.images["right"][900, 600], [0, 0, 200])


def test_ins_ground_truth_with_euler_order(trav):
    ds = open_robotcar(trav)
    T_stereo_ins = sdk_pose(-1.7132, 0.1181, 1.1948, -0.0125, 0.0400, 0.0050)
    n, e, d, r, p, y = ROBOTCAR_INS_ROWS[0]
    T_ned_ins = sdk_pose(n, e, d, r, p, y)
    T_enu_ned = np.array([[0.0, 1, 0, -620000.0], [1, 0, 0, -5735000.0], [0, 0, -1, 0], [0, 0, 0, 1]])
    want = T_enu_ned @ T_ned_ins @ np.linalg.inv(T_stereo_ins) @ G_LEFT
    np.testing.assert_allclose(ds.gt.poses[0], want, atol=1e-9)
    # frame 1 (62.5 ms) is interpolated between the INS rows at 0 and 80 ms; frame 2 lies after them
    np.testing.assert_array_equal(ds.gt.frame_ids, [0, 1])
    n1, e1, d1 = ROBOTCAR_INS_ROWS[1][:3]
    a = 62.5 / 80
    ins_pos = np.array([n + a * (n1 - n), e + a * (e1 - e), d + a * (d1 - d)])
    np.testing.assert_allclose(ds.T_enu_ned(), T_enu_ned)
    T_ned_ins_1 = np.linalg.inv(T_enu_ned) @ ds.gt.poses[1] @ np.linalg.inv(G_LEFT) @ T_stereo_ins
    np.testing.assert_allclose(T_ned_ins_1[:3, 3], ins_pos, atol=1e-6)
    assert ds[2].gt_pose is None
    # the camera looks along the vehicle's x axis, i.e. yaw 1.2 rad from north towards east
    fwd = ds.gt.poses[0][:3, 2]
    assert np.arctan2(fwd[0], fwd[1]) == pytest.approx(1.2 + 0.005, abs=0.05)


def test_gps_fixes(trav):
    ds = open_robotcar(trav)
    track = ds.gps_track()
    assert len(track) == 1
    fix = track[0]
    np.testing.assert_allclose(fix.position, [201.0, 101.0, 110.0])
    np.testing.assert_allclose(fix.sigma, [2.5, 1.5, 3.5])
    assert fix.timestamp == pytest.approx((ROBOTCAR_T0_US + 60000) * 1e-6)
    assert ds[1].gps is fix and ds[0].gps is None and ds[2].gps is None


def test_vo_chaining(trav):
    ds = open_robotcar(trav)
    vo = ds.vo_trajectory(frame="stereo")
    np.testing.assert_allclose(vo.timestamps, (ROBOTCAR_T0_US + 62500 * np.arange(3)) * 1e-6)
    A, B = (sdk_pose(*r) for r in ROBOTCAR_VO_ROWS)
    np.testing.assert_allclose(vo.poses[0], np.eye(4))
    np.testing.assert_allclose(vo.poses[1], A, atol=1e-12)
    np.testing.assert_allclose(vo.poses[2], A @ B, atol=1e-12)
    cam = ds.vo_trajectory()
    np.testing.assert_allclose(cam.poses[2], np.linalg.inv(G_LEFT) @ A @ B @ G_LEFT, atol=1e-12)
    # forward motion of the vehicle (x) is the camera's z
    assert cam.poses[1][2, 3] == pytest.approx(0.9)


def test_lut_undistortion(tmp_path):
    trav = write_robotcar(tmp_path, n=1, gps=False, vo=False)
    models = tmp_path / "robotcar-sdk" / "models"
    yy, xx = np.mgrid[0:960, 0:1280].astype(np.float64)
    # a LUT that samples the raw image 2 columns to the right: a pure shift we can see
    for name in ("stereo_wide_left", "stereo_wide_right"):
        np.stack([(xx + 2).ravel(), yy.ravel()]).tofile(models / f"{name}_distortion_lut.bin")
    ds = open_robotcar(trav)
    assert ds.undistorted and ds.rig.rectified
    m = read_camera_model(models, "stereo_wide_left", (1280, 960), True)
    assert m.lut[0][5, 7] == 9.0 and m.lut[1][5, 7] == 5.0
    assert ds[0].images["left"][160, 640, 0] == 200  # red (RGB) in the top band
    with pytest.raises(DatasetError, match="undistort=True"):
        open_robotcar(write_robotcar(tmp_path / "b", n=1, gps=False, vo=False), undistort=True)


def test_shared_sdk_files():
    if not SDK.is_dir():
        pytest.skip(f"shared data not found: {SDK}")
    m = read_camera_model(SDK / "models", "stereo_wide_right", (1280, 960), True)
    assert (m.fx, m.cx) == (983.044006, 643.646973) and m.G_camera_image[1, 3] == pytest.approx(0.239983)
    T = read_extrinsics(SDK / "extrinsics", "ins")
    np.testing.assert_allclose(T, sdk_pose(-1.7132, 0.1181, 1.1948, -0.0125, 0.0400, 0.0050), atol=1e-12)
    np.testing.assert_allclose(read_extrinsics(SDK / "extrinsics", "stereo"), np.eye(4))


def test_registered_sequences_and_missing_data(tmp_path):
    seqs = sequences()
    want = {"robotcar-day": ("2015-05-19-14-06-38", "day", None),
            "robotcar-night": ("2014-12-10-18-10-50", "night", "robotcar-day"),
            "robotcar-snow": ("2015-02-03-08-45-10", "snow", "robotcar-day"),
            "robotcar-rain": ("2015-10-29-12-18-17", "rain", "robotcar-day")}
    for name, (folder, cond, ref) in want.items():
        s = seqs[name]
        assert (s.loader, s.relpath, s.condition, s.reference) == ("robotcar", f"robotcar/{folder}", cond, ref)
        assert default_reference(name) == ref
    with pytest.raises(DatasetNotFoundError, match=r"2014-12-10-18-10-50.*stereo.timestamps.*robotcar-dataset"):
        open_sequence("robotcar-night", root=tmp_path)
    # the registered name opens the traversal under the data root, with its name and condition
    write_robotcar(tmp_path / "robotcar", n=2, gps=False, vo=False)
    ds = open_sequence("robotcar-night", root=tmp_path)
    assert (ds.name, ds.condition, len(ds)) == ("robotcar-night", "night", 2)


def test_bad_inputs(tmp_path):
    trav = write_robotcar(tmp_path, n=3)
    ts = trav / "stereo.timestamps"
    good = ts.read_text()
    ts.write_text(good.replace(f"{ROBOTCAR_T0_US + 62500} 1", f"{ROBOTCAR_T0_US - 5} 1"))
    with pytest.raises(FileFormatError, match=r"stereo.timestamps:2.*increasing"):
        open_robotcar(trav)
    ts.write_text(good + "12345\n")
    with pytest.raises(FileFormatError, match=r"stereo.timestamps:4"):
        open_robotcar(trav)
    ts.write_text(good)
    ins = trav / "gps" / "ins.csv"
    lines = ins.read_text().splitlines()
    ins.write_text("\n".join(lines[:2] + [lines[2][:30]]) + "\n")
    with pytest.raises(FileFormatError, match=r"ins.csv:3"):
        open_robotcar(trav)
    ins.write_text("timestamp,northing,easting\n1,2,3\n")
    with pytest.raises(FileFormatError, match=r"ins.csv:1.*roll"):
        open_robotcar(trav)
    ins.unlink()
    vo = trav / "vo" / "vo.csv"
    vo.write_text(vo.read_text().splitlines()[0] + "\n1,0,0.1,0,0\n")
    with pytest.raises(FileFormatError, match=r"vo.csv:2"):
        open_robotcar(trav).vo_trajectory()
    bad = trav / "stereo" / "right" / f"{ROBOTCAR_T0_US + 62500}.png"
    bad.write_bytes(b"\x89PNG\r\n")
    with pytest.raises(BadFrameError, match=bad.name):
        open_robotcar(trav)[1]
    ds = open_robotcar(trav, on_bad_frame="skip")
    assert [f.index for f in ds] == [0, 2] and ds.skipped[0].path == bad


def test_missing_sdk_and_extrinsics(tmp_path):
    trav = write_robotcar(tmp_path, n=1, gps=False, vo=False, sdk=False)
    with pytest.raises(DatasetError, match=r"robotcar-sdk/models.*sdk_root"):
        open_robotcar(trav)
    sdk = tmp_path / "elsewhere"
    (sdk / "models").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"stereo_wide_left.txt"):
        open_robotcar(trav, sdk_root=sdk)


def test_cli_run_without_data_is_one_clear_error(tmp_path):
    env = {**os.environ, "SLAM_DATA": str(tmp_path)}
    r = subprocess.run([sys.executable, "-m", "slam", "run", "--sequence", "robotcar-night"],
                       capture_output=True, text=True, env=env, timeout=60)
    if "No such command" in r.stderr or "from 'slam.pipeline'" in r.stderr or "No module named 'slam.pipeline'" in r.stderr:
        pytest.skip("`slam run` / slam.pipeline is not there yet")
    assert r.returncode == 1
    assert "2014-12-10-18-10-50" in r.stderr + r.stdout and "robotcar-dataset.robots.ox.ac.uk" in r.stderr + r.stdout
    assert "Traceback" not in r.stderr


def test_vectorised_poses_match_the_sdk_formula():
    from slam.datasets.common import poses_at
    from slam.datasets.robotcar.sdk import xyzrpy_poses
    from slam.geometry import Trajectory, interpolate

    rng = np.random.default_rng(5)
    rows = rng.uniform(-3, 3, (6, 6))
    np.testing.assert_allclose(xyzrpy_poses(rows), np.stack([sdk_pose(*r) for r in rows]), atol=1e-12)
    traj = Trajectory(np.arange(6) * 0.02, xyzrpy_poses(rows * 0.1))
    got = poses_at(traj, np.array([-0.01, 0.0, 0.013, 0.05, 0.2]), max_gap=0.03)
    assert got[0] is None and got[4] is None
    np.testing.assert_array_equal(got[1], traj.poses[0])
    np.testing.assert_allclose(got[2], interpolate(traj.poses[0], traj.poses[1], 0.65), atol=1e-12)
    np.testing.assert_allclose(got[3], interpolate(traj.poses[2], traj.poses[3], 0.5), atol=1e-12)
