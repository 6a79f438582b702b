"""EuRoC loader on a generated ASL-layout sequence with the published MH_01 calibration."""

from __future__ import annotations

import numpy as np
import pytest

from slam.datasets import open_sequence
from slam.datasets.common import BadFrameError
from slam.datasets.euroc import open_euroc
from slam.errors import DatasetError, DatasetNotFoundError, FileFormatError
from slam.geometry import inverse, transform_points

from .fixtures_euroc import EUROC_POINTS_CAM0, EUROC_T0_NS, EUROC_T_BS0, euroc_body_pose, write_euroc


@pytest.fixture(scope="module")
def euroc(tmp_path_factory):
    return write_euroc(tmp_path_factory.mktemp("euroc") / "MH_01_easy", n=3)


def _centroid(img: np.ndarray, uv: np.ndarray, r: int = 6) -> np.ndarray:
    u0, v0 = int(round(uv[0])), int(round(uv[1]))
    win = img[v0 - r:v0 + r + 1, u0 - r:u0 + r + 1].astype(np.float64)
    win = np.clip(win - 20.0, 0, None)  # ignore the faint tails
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return np.array([u0 + (win * xx).sum() / win.sum(), v0 + (win * yy).sum() / win.sum()])


def test_rectified_pair_projects_points_consistently(euroc):
    ds = open_sequence(f"euroc:{euroc}")
    rig = ds.rig
    assert rig.rectified and rig.is_stereo
    assert rig.baseline == pytest.approx(0.110, abs=0.002)  # EuRoC's VI-sensor baseline
    np.testing.assert_allclose(rig.T_left_right[:3, 3], [rig.baseline, 0, 0])
    f_px = rig.left.fx
    assert rig.right.fx == f_px and rig.right.cy == rig.left.cy
    for k in range(len(ds)):
        frame = ds[k]
        t = frame.timestamp - EUROC_T0_NS * 1e-9
        P_w = transform_points(euroc_body_pose(t) @ EUROC_T_BS0, EUROC_POINTS_CAM0)
        X_left = transform_points(inverse(frame.gt_pose), P_w)  # the points in the rectified left camera
        np.testing.assert_allclose(X_left[:, 2], EUROC_POINTS_CAM0[:, 2], rtol=0.05)
        uv_l = rig.left.project(X_left)
        uv_r = rig.right.project(transform_points(inverse(rig.T_left_right), X_left))
        np.testing.assert_allclose(uv_l[:, 1], uv_r[:, 1], atol=1e-9)
        np.testing.assert_allclose(uv_l[:, 0] - uv_r[:, 0], f_px * rig.baseline / X_left[:, 2], rtol=1e-9)
        for j in range(len(P_w)):
            ml = _centroid(frame.images["left"], uv_l[j])
            mr = _centroid(frame.images["right"], uv_r[j])
            np.testing.assert_allclose(ml, uv_l[j], atol=0.3)
            np.testing.assert_allclose(mr, uv_r[j], atol=0.3)
            assert abs(ml[1] - mr[1]) < 0.3  # same row after rectification
            assert ml[0] - mr[0] == pytest.approx(f_px * rig.baseline / X_left[j, 2], abs=0.4)


def test_timestamps_and_gt(euroc):
    ds = open_euroc(euroc)
    assert ds.name == "MH_01_easy" and len(ds) == 3
    np.testing.assert_allclose(ds.timestamps - EUROC_T0_NS * 1e-9, [0.0, 0.05, 0.1], atol=1e-6)
    assert ds.timestamps.dtype == np.float64
    assert len(ds.gt) == 3
    R1 = ds.rect.R1
    T_b_l = EUROC_T_BS0.copy()
    T_b_l[:3, :3] = EUROC_T_BS0[:3, :3] @ R1.T
    for k in range(3):
        want = euroc_body_pose(0.05 * k) @ T_b_l
        np.testing.assert_allclose(ds.gt.poses[k], want, atol=1e-6)
    np.testing.assert_allclose(ds.rig.T_body_left, T_b_l, atol=1e-12)
    img = ds[0].images["left"]
    assert img.shape == (480, 752) and img.dtype == np.uint8


def test_raw_mode_keeps_distortion(euroc):
    ds = open_euroc(euroc / "mav0", rectify=False)
    assert ds.name == "MH_01_easy" and not ds.rig.rectified and ds.rig.left.distorted
    assert ds.rig.left.fx == 458.654


def test_no_ground_truth(tmp_path):
    ds = open_euroc(write_euroc(tmp_path / "s", n=2, gt=False, blobs=False))
    assert ds.gt is None


def test_missing_folder_and_calibration(tmp_path):
    with pytest.raises(DatasetNotFoundError, match="ethz"):
        open_sequence(f"euroc:{tmp_path / 'none'}")
    root = write_euroc(tmp_path / "s", n=2, blobs=False)
    (root / "mav0" / "cam1" / "sensor.yaml").unlink()
    with pytest.raises(DatasetError, match=r"cam1/sensor.yaml"):
        open_euroc(root)


def test_bad_sensor_yaml(tmp_path):
    root = write_euroc(tmp_path / "s", n=2, blobs=False)
    y = root / "mav0" / "cam0" / "sensor.yaml"
    y.write_text(y.read_text().replace("intrinsics: [458.654, 457.296, 367.215, 248.375]", "intrinsics: [458.654]"))
    with pytest.raises(FileFormatError, match=r"cam0/sensor.yaml.*intrinsics"):
        open_euroc(root)
    root = write_euroc(tmp_path / "t", n=2, blobs=False)
    y = root / "mav0" / "cam0" / "sensor.yaml"
    text = y.read_text()
    start = text.index("distortion_coefficients:")
    y.write_text(text[:start] + "distortion_coefficients: [a, b, c, d]\n")  # numpy's ValueError before
    with pytest.raises(FileFormatError, match=r"cam0/sensor.yaml.*distortion_coefficients"):
        open_euroc(root)


def test_truncated_and_non_monotonic_csv(tmp_path):
    root = write_euroc(tmp_path / "s", n=3, blobs=False)
    csv = root / "mav0" / "cam0" / "data.csv"
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join(lines[:3] + [lines[3].split(",")[0]]) + "\n")
    with pytest.raises(FileFormatError, match=r"cam0/data.csv:4"):
        open_euroc(root)
    csv.write_text("\n".join([lines[0], lines[2], lines[1], lines[3]]) + "\n")
    with pytest.raises(FileFormatError, match=r"cam0/data.csv:3.*increasing"):
        open_euroc(root)


def test_unreadable_image(tmp_path):
    root = write_euroc(tmp_path / "s", n=3, blobs=False)
    bad = root / "mav0" / "cam1" / "data" / f"{EUROC_T0_NS + 50_000_000}.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(BadFrameError, match=bad.name):
        open_euroc(root)[1]
    ds = open_euroc(root, on_bad_frame="skip")
    assert [f.index for f in ds] == [0, 2] and ds.skipped[0].path == bad


def test_real_v102_groundtruth_file(tmp_path):
    from slam.trajectory_io import read_euroc

    from .fixtures import shared

    src = shared("trajectories") / "V102_groundtruth.csv"
    if not src.is_file():
        pytest.skip(f"shared data not found: {src}")
    ref = read_euroc(src)
    t0_ns = int(src.read_text().splitlines()[500].split(",")[0]) + 2_000_000  # between two 200 Hz rows
    root = write_euroc(tmp_path / "V1_02_medium", n=2, gt=False, blobs=False, t0_ns=t0_ns)
    (root / "mav0" / "state_groundtruth_estimate0").mkdir()
    (root / "mav0" / "state_groundtruth_estimate0" / "data.csv").symlink_to(src)
    ds = open_euroc(root)
    assert len(ds.gt) == 2
    from slam.geometry import interpolate

    j = int(np.searchsorted(ref.timestamps, ds.timestamps[0]))
    a = (ds.timestamps[0] - ref.timestamps[j - 1]) / (ref.timestamps[j] - ref.timestamps[j - 1])
    assert 0 < a < 1
    want = interpolate(ref.poses[j - 1], ref.poses[j], a) @ ds.rig.T_body_left
    np.testing.assert_allclose(ds.gt.poses[0], want, atol=1e-9)
