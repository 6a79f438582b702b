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
    # Yaw from the track direction over one step (a 4.996 m chord): sigma = sqrt(2) |sigma_xy| / chord.
    chord = 2 * 50.0 * np.sin(0.05)  # between fixes interpolated on the polygon: within 1 %
    assert np.isclose(info[2, 2], 1 / (np.sqrt(2) * np.hypot(2.0, 2.0) / chord) ** 2, rtol=1e-2)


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
