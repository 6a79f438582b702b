import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from slam.geometry import (
    Trajectory,
    associate,
    compose,
    from_euler_zyx,
    from_quat,
    from_rotvec,
    interpolate,
    inverse,
    is_se3,
    make_pose,
    relative,
    rotation_angle,
    to_quat,
    to_rotvec,
    transform_points,
)

floats = st.floats(-10, 10, allow_nan=False)
vec3 = st.tuples(floats, floats, floats).map(np.array)
# rotation vectors with angle < pi (the axis-angle chart is unique there)
rotvecs = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(0.0, 3.0)).filter(
    lambda v: np.linalg.norm(v[:3]) > 1e-3
).map(lambda v: np.array(v[:3]) / np.linalg.norm(v[:3]) * v[3])
poses = st.tuples(rotvecs, vec3).map(lambda rt: from_rotvec(rt[0], rt[1]))


@settings(max_examples=60, deadline=None)
@given(poses)
def test_inverse_is_inverse(T):
    assert is_se3(T)
    np.testing.assert_allclose(T @ inverse(T), np.eye(4), atol=1e-10)
    np.testing.assert_allclose(inverse(inverse(T)), T, atol=1e-10)


@settings(max_examples=60, deadline=None)
@given(poses, poses, poses)
def test_composition_is_associative_and_relative_undoes_it(A, B, C):
    np.testing.assert_allclose(compose(compose(A, B), C), compose(A, compose(B, C)), atol=1e-8)
    np.testing.assert_allclose(relative(A, A @ B), B, atol=1e-8)
    np.testing.assert_allclose(inverse(A @ B), inverse(B) @ inverse(A), atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(poses)
def test_quaternion_and_rotvec_round_trips(T):
    q = to_quat(T)
    assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(from_quat(q, T[:3, 3]), T, atol=1e-10)
    np.testing.assert_allclose(from_rotvec(to_rotvec(T), T[:3, 3]), T, atol=1e-9)
    np.testing.assert_allclose(rotation_angle(T), np.linalg.norm(to_rotvec(T)), atol=1e-6)


def test_stacked_inverse_and_quat():
    rng = np.random.default_rng(0)
    Ts = np.stack([from_rotvec(rng.normal(size=3), rng.normal(size=3)) for _ in range(5)])
    Ti = inverse(Ts)
    for k in range(5):
        np.testing.assert_allclose(Ti[k], np.linalg.inv(Ts[k]), atol=1e-12)
    np.testing.assert_allclose(from_quat(to_quat(Ts), Ts[:, :3, 3]), Ts, atol=1e-10)


def test_transform_points_matches_homogeneous():
    T = from_rotvec([0.1, -0.2, 0.3], [1, 2, 3])
    p = np.array([[1.0, 0, 0], [0, 2, -1]])
    ph = np.c_[p, np.ones(2)] @ T.T
    np.testing.assert_allclose(transform_points(T, p), ph[:, :3])


def test_interpolation_endpoints_and_midpoint():
    T0 = make_pose(np.eye(3), [0, 0, 0])
    T1 = from_rotvec([0, 0, np.pi / 2], [2, 0, 0])
    np.testing.assert_allclose(interpolate(T0, T1, 0.0), T0, atol=1e-12)
    np.testing.assert_allclose(interpolate(T0, T1, 1.0), T1, atol=1e-12)
    mid = interpolate(T0, T1, 0.5)
    np.testing.assert_allclose(to_rotvec(mid), [0, 0, np.pi / 4], atol=1e-12)
    np.testing.assert_allclose(mid[:3, 3], [1, 0, 0])


def test_euler_zyx_order():
    # R = Rz(yaw) Ry(pitch) Rx(roll)
    r, p, y = 0.1, -0.2, 0.3
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(from_euler_zyx(r, p, y)[:3, :3], Rz @ Ry @ Rx, atol=1e-12)


def test_associate_nearest_within_max_diff_one_to_one():
    a = np.array([0.0, 0.1, 0.2, 0.3, 0.5])
    b = np.array([0.001, 0.099, 0.104, 0.29, 0.9])
    m = associate(a, b, max_diff=0.011)
    assert m.a.tolist() == [0, 1, 3]
    assert m.b.tolist() == [0, 1, 3]
    assert len(associate(a, np.array([]), 0.1)) == 0


def test_trajectory_chaining_and_length():
    rel = np.stack([make_pose(np.eye(3), [1, 0, 0])] * 4)
    tr = Trajectory.from_relative(np.arange(5.0), rel)
    np.testing.assert_allclose(tr.positions[:, 0], np.arange(5.0))
    assert tr.path_length() == pytest.approx(4.0)
    assert tr.is_monotonic()
