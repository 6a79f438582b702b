"""RGB-D VO, KISS-ICP on depth clouds and monocular VO on real data (7-Scenes, KITTI snippet)."""

from __future__ import annotations

import numpy as np
import pytest

from frontend.lidar import depth_to_cloud
from frontend.registry import create_source
from frontend_data import KITTI, SEVEN, ate, chain, kitti_frames, kitti_rig, need, seven_frames, seven_rig


@pytest.fixture(scope="module")
def seven():
    need(SEVEN)
    return seven_frames(SEVEN, limit=60)


def test_rgbd_60_frames(seven):
    frames, gt = seven
    src = create_source("rgbd", seven_rig())
    steps = [src.step(t, im) for t, im in frames]
    assert all(s.ok for s in steps)
    assert ate(chain(steps), gt) < 0.1
    assert all(np.all(np.linalg.eigvalsh(s.information) > 0) for s in steps[1:])


def test_rgbd_black_frames(seven):
    frames, _ = seven
    black = {"rgb": np.zeros_like(frames[0][1]["rgb"]), "depth": np.zeros_like(frames[0][1]["depth"])}
    seq = frames[:10] + [(frames[9][0] + 0.001 * (k + 1), black) for k in range(5)] + frames[10:25]
    src = create_source("rgbd", seven_rig())
    steps = [src.step(t, im) for t, im in seq]
    assert all(s.ok for s in steps[:10]) and not any(s.ok for s in steps[10:16])
    assert all(s.ok for s in steps[16:])


def test_rgbd_missing_depth_is_an_error(seven):
    src = create_source("rgbd", seven_rig())
    with pytest.raises(ValueError, match="depth"):
        src.step(0.0, {"rgb": seven[0][0][1]["rgb"]})


def test_depth_to_cloud_backprojects():
    K = np.array([[500.0, 0, 4], [0, 500.0, 3], [0, 0, 1]])
    d = np.zeros((6, 8), np.float32)
    d[3, 4] = 2.0  # the principal point
    d[0, 0] = 1.0
    c = depth_to_cloud(d, K, stride=1)
    assert len(c) == 2
    assert np.allclose(c[np.argmax(c[:, 2])], [0, 0, 2])
    assert np.allclose(c[np.argmin(c[:, 2])], [-4 / 500, -3 / 500, 1])


def test_kiss_icp_on_depth_clouds(seven):
    frames, gt = seven
    src = create_source("kiss-icp", seven_rig())
    steps = [src.step(t, im) for t, im in frames[::2]]
    assert all(s.ok for s in steps)
    assert ate(chain(steps), gt[::2]) < 0.1
    bad = src.step(99.0, {"depth": np.zeros_like(frames[0][1]["depth"])})
    assert not bad.ok and not bad.information.any()


def test_kiss_icp_on_point_clouds():
    # A synthetic room sampled from a moving sensor: ICP must recover the translation.
    rng = np.random.default_rng(3)
    walls = []
    for axis in range(3):
        for side in (-4.0, 4.0):
            p = rng.uniform(-4, 4, (4000, 3))
            p[:, axis] = side
            walls.append(p)
    room = np.concatenate(walls)
    src = create_source("kiss-icp", None, profile="indoor", max_range=10.0)
    T = np.eye(4)
    for k in range(10):
        pos = np.array([0.05 * k, 0.02 * k, 0.0])
        s = src.step(0.1 * k, {}, room - pos)
        assert s.ok
        T = T @ s.T_prev_curr
    assert np.allclose(T[:3, 3], [0.45, 0.18, 0.0], atol=0.02)


def test_mono_kitti_sim3():
    need(KITTI)
    frames, gt = kitti_frames(KITTI, limit=30)
    src = create_source("mono", kitti_rig())
    steps = [src.step(t, {"left": im["left"]}) for t, im in frames]
    assert sum(s.ok for s in steps) >= 28
    assert ate(chain(steps), gt, sim3=True) < 1.5


def test_mono_scale_from_depth(seven):
    frames, gt = seven
    src = create_source("mono", seven_rig(), scale_from="depth")
    steps = [src.step(t, im) for t, im in frames]
    assert any("initialised" in s.message for s in steps)
    est = chain(steps)
    # Metric scale from the depth image: se3 (no scale) ATE is already small.
    assert ate(est, gt) < 0.15


def test_mono_black_frames_fail_then_reinitialise():
    need(KITTI)
    frames, _ = kitti_frames(KITTI, limit=16)
    black = {"left": np.zeros_like(frames[0][1]["left"])}
    seq = [(t, {"left": im["left"]}) for t, im in frames[:6]] + [(0.55 + 0.01 * k, black) for k in range(5)] + \
          [(t, {"left": im["left"]}) for t, im in frames[6:]]
    src = create_source("mono", kitti_rig())
    steps = [src.step(t, im) for t, im in seq]
    assert all(s.ok for s in steps[:6])
    assert not any(s.ok for s in steps[6:12])  # black, then the new reference frame
    assert all(not s.information.any() for s in steps[6:12])
    # Re-initialising needs parallax (here 2 frames, reported not-ok), then tracking is back.
    assert any("initialised" in s.message for s in steps[12:15])
    assert all(s.ok for s in steps[15:])


@pytest.mark.parametrize("carry", [True, False])
def test_mono_restart_carries_the_scale(carry):
    """After a loss (black frames) the new map takes the last tracked speed as its scale: the steps
    after the restart have the length of the steps before it (relative to the truth), where a fresh
    arbitrary scale (carry_scale=False) makes the first baseline 1."""
    need(KITTI)
    frames, gt = kitti_frames(KITTI, limit=30)
    black = {"left": np.zeros_like(frames[0][1]["left"])}
    seq = [(t, {"left": im["left"]}) for t, im in frames[:12]] + [(0.55 + 0.01 * k, black) for k in range(2)] + \
          [(t, {"left": im["left"]}) for t, im in frames[12:]]
    src = create_source("mono", kitti_rig(), carry_scale=carry)
    steps = [src.step(t, im) for t, im in seq]
    assert any("carried" in s.message for s in steps) == carry
    truth = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)  # gt step lengths, frames 0..29
    est = [np.linalg.norm(s.T_prev_curr[:3, 3]) if s.ok else np.nan for s in steps]
    before = np.nanmedian(np.array(est[1:12]) / truth[:11])
    after = np.nanmedian(np.array(est[-10:]) / truth[-10:])
    if carry:
        assert 0.7 < after / before < 1.4, (before, after)
    else:
        assert not 0.7 < after / before < 1.4, (before, after)


def test_rgbd_information_follows_whether_the_depth_is_registered():
    """The information scale is a fact of the data, not a tuning: registered depth (the town, TUM)
    gets the PnP tracker's KITTI-calibrated 0.01, unregistered depth (7-Scenes) the 7-Scenes-
    calibrated 0.001; the same step, ten times the information."""
    from dataclasses import replace

    from slam.datasets.registry import open_sequence

    ds = open_sequence("synthetic-day", width=256, height=192, frames=12, lidar=False)
    assert ds.rig.depth_registered
    frames = [ds[i] for i in range(12)]
    info = {}
    for registered in (True, False):
        src = create_source("rgbd", replace(ds.rig, depth_registered=registered))
        steps = [src.step(f.timestamp, f.images) for f in frames]
        assert all(s.ok for s in steps)
        info[registered] = steps[-1].information
    np.testing.assert_allclose(info[True], 10.0 * info[False], rtol=1e-9)


def test_sevenscenes_states_its_depth_is_not_registered():
    need(SEVEN)
    from slam.datasets.registry import open_sequence

    assert not open_sequence(f"7scenes:{SEVEN}").rig.depth_registered


def test_left_perturbation_information_becomes_the_right_one():
    """Open3D's RGB-D information is for exp(xi) T; the sources report T exp(xi). Sampled: left
    perturbations of a turned, moved T, read back on the right, have the converted covariance."""
    import cv2

    from frontend.geometry_utils import left_to_right_information

    rng = np.random.default_rng(3)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([0.1, 0.5, -0.2]))[0]
    T[:3, 3] = [0.4, -0.2, 1.5]
    A = rng.normal(size=(6, 6))
    info_left = A @ A.T + np.eye(6) * 5.0
    info_left *= 1e4  # small perturbations: first order holds
    xs = rng.multivariate_normal(np.zeros(6), np.linalg.inv(info_left), size=4000)

    def exp(xi):
        E = np.eye(4)
        E[:3, :3] = cv2.Rodrigues(xi[:3])[0]
        E[:3, 3] = xi[3:]  # first order: the SE(3) exp's V ~ I for these sizes
        return E

    right = []
    for xi in xs:
        D = np.linalg.inv(T) @ exp(xi) @ T  # T exp(xi_right) = exp(xi_left) T
        right.append(np.r_[cv2.Rodrigues(D[:3, :3])[0].ravel(), D[:3, 3]])
    emp = np.cov(np.array(right).T)
    model = np.linalg.inv(left_to_right_information(info_left, T))
    assert np.abs(emp - model).max() < 0.1 * np.abs(model).max()
    unconverted = np.linalg.inv(info_left)
    assert np.abs(emp - unconverted).max() > 0.3 * np.abs(model).max()  # the left one is wrong here


def test_kiss_icp_deskew_without_point_times_is_a_clear_error():
    # KISS-ICP turned the all-zero point times into NaN and aborted the whole process (SOPHUS_ENSURE)
    from frontend.lidar import KissIcpOdometry

    with pytest.raises(ValueError, match="deskew needs per-point timestamps"):
        KissIcpOdometry(deskew=True)
