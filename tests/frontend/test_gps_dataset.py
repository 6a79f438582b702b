"""GPS and dataset-provided odometry on generated tracks with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from frontend.registry import create_source


def _circle(n=40, r=50.0):
    t = np.arange(n, dtype=float)
    p = np.column_stack([r * np.cos(t / 10), r * np.sin(t / 10), 0.1 * t])
    return t, p


def test_gps_chain_reproduces_track():
    t, p = _circle()
    g = create_source("gps", track_timestamps=t, track_positions=p, sigma=2.0)
    steps = [g.step(ts, {}) for ts in t[:-1] + 0.5]
    assert all(s.ok for s in steps)
    # Anchor the chain at the first body pose (first fix, heading along the track).
    first = g.fix(0.5)
    T = np.eye(4)
    for k, s in enumerate(steps):
        T = T @ s.T_prev_curr
        if k == 0:
            continue
        # Position relative to the first fix, expressed in the first body frame, matches the track.
        d = np.linalg.norm(T[:3, 3]) - np.linalg.norm(g.fix(t[k] + 0.5).position - first.position)
        assert abs(d) < 1e-6
    # Heading follows the track: total yaw change = angle swept by the circle (38 steps of 0.1 rad).
    yaw = np.arctan2(T[1, 0], T[0, 0])
    assert abs(np.angle(np.exp(1j * (yaw - 3.7)))) < 0.15
    info = steps[5].information
    assert np.isclose(info[3, 3], 1 / (2 * 2.0**2)) and np.isclose(info[5, 5], 1 / (2 * 2.0**2))
    # Yaw from a centred line fit over +-3 fixes: two consecutive fits share most fixes, so a
    # step's yaw is far surer than one chord's (sqrt(2) |sigma_xy| / 5 m = 0.8 rad)
    assert 1 / np.sqrt(info[2, 2]) < 0.2


def _arc(n=60):
    t = np.arange(0, float(n))  # 1 Hz fixes, 10 m/s along a gentle arc
    s = 10.0 * t
    return t, np.column_stack([s, 200.0 * (1 - np.cos(s / 200.0)), np.zeros_like(s)])


def test_gps_information_matches_the_errors_of_noisy_fixes():
    """A frame per fix: the steps' sigmas (yaw, along-track) are those of steps from noisy fixes."""
    rng = np.random.default_rng(0)
    t, p = _arc()
    frames = np.arange(20.0, 40.0, 1.0) + 0.5

    def chain(pos):
        g = create_source("gps", track_timestamps=t, track_positions=pos, sigma=1.5)
        return [g.step(f, {}) for f in frames]

    clean = chain(p)
    E = np.array([[np.linalg.inv(c.T_prev_curr) @ n.T_prev_curr for c, n in zip(clean[1:], noisy[1:])]
                  for noisy in (chain(p + rng.normal(0, 1.5, p.shape) * [1, 1, 0]) for _ in range(200))])
    yaw_err = np.arctan2(E[..., 1, 0], E[..., 0, 0])
    sig_yaw = np.array([1 / np.sqrt(c.information[2, 2]) for c in clean[1:]])
    sig_x = np.array([1 / np.sqrt(c.information[3, 3]) for c in clean[1:]])
    ratio_yaw = np.median(np.sqrt(np.mean(yaw_err**2, axis=0)) / sig_yaw)
    ratio_x = np.median(np.sqrt(np.mean(E[..., 0, 3] ** 2, axis=0)) / sig_x)
    assert 0.8 < ratio_yaw < 1.25, ratio_yaw
    assert 0.4 < ratio_x <= 1.05, ratio_x  # two frames half a fix off the fixes: sigma^2 / 2 of 2 sigma^2 claimed


def test_gps_steps_inside_one_fix_interval_are_not_surer_together_than_two_fixes():
    t, p = _arc()
    g = create_source("gps", track_timestamps=t, track_positions=p, sigma=2.0)
    steps = [g.step(f, {}) for f in np.arange(20.0, 21.01, 0.25)]
    var = sum(1 / s.information[3, 3] for s in steps[1:])  # four steps across fixes 20 -> 21
    assert np.isclose(var, 2 * 2.0**2)


def test_gps_steps_are_of_the_forward_looking_camera_with_a_rig():
    from frontend.base import CameraModel, StereoRig

    t = np.arange(0, 20.0)
    p = np.column_stack([10.0 * t, np.zeros_like(t), np.zeros_like(t)])  # east at 10 m/s
    cam = CameraModel.from_params(100.0, 100.0, 50.0, 40.0, 100, 80)
    with_rig = create_source("gps", StereoRig(left=cam), track_timestamps=t, track_positions=p, sigma=2.0)
    bare = create_source("gps", track_timestamps=t, track_positions=p, sigma=2.0)
    for g, forward in ((with_rig, [0, 0, 10.0]), (bare, [10.0, 0, 0])):
        g.step(5.0, {})
        s = g.step(6.0, {})
        assert np.allclose(s.T_prev_curr[:3, 3], forward, atol=1e-9)
        assert np.allclose(s.T_prev_curr[:3, :3], np.eye(3), atol=1e-9)
    s, b = with_rig.step(7.0, {}), bare.step(7.0, {})  # the camera's yaw is about its y axis (down)
    assert np.isclose(s.information[1, 1], b.information[2, 2]) and np.isclose(s.information[5, 5], b.information[3, 3])


def test_gps_outside_track_and_fixes():
    t, p = _circle(10)
    g = create_source("gps", track_timestamps=t, track_positions=p, sigma=[1.0, 1.0, 4.0])
    assert g.step(-5.0, {}).ok is False
    assert g.step(0.0, {}).ok and g.step(1.0, {}).ok
    assert not g.step(100.0, {}).ok
    assert len(g.fixes) == 10 and np.allclose(g.fixes[3].sigma, [1, 1, 4])
    assert np.allclose(g.fix(2.5).position, (p[2] + p[3]) / 2)


def test_gps_bad_input():
    with pytest.raises(ValueError, match="track_timestamps"):
        create_source("gps")
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        create_source("gps", track_timestamps=np.arange(3.0), track_positions=np.zeros((4, 3)))


def test_dataset_odometry_lookup_and_interpolation():
    t = np.arange(0, 10.0)
    R = Rotation.from_euler("z", 0.1 * t[:, None]).as_matrix()
    P = np.tile(np.eye(4), (10, 1, 1))
    P[:, :3, :3] = R
    P[:, :3, 3] = np.column_stack([t, 0 * t, 0 * t])
    src = create_source("dataset", trajectory_timestamps=t, trajectory_poses=P)
    s0 = src.step(2.0, {})
    s1 = src.step(3.5, {})
    assert s0.ok and s1.ok
    expect = np.linalg.inv(P[2]) @ P[3]
    expect[:3, :3] = Rotation.from_euler("z", 0.15).as_matrix()
    expect[:3, 3] = P[2, :3, :3].T @ np.array([1.5, 0, 0])
    assert np.allclose(s1.T_prev_curr, expect, atol=1e-9)
    assert np.all(np.diag(s1.information) > 0)
    gap = src.step(50.0, {})
    assert not gap.ok and not gap.information.any()
    assert not src.step(4.0, {}).ok  # resumed: the motion across the gap is not claimed
    assert src.step(5.0, {}).ok


def test_dataset_odometry_needs_a_trajectory():
    with pytest.raises(ValueError, match="trajectory_timestamps"):
        create_source("dataset")
