"""PnP and its information matrix on synthetic points with a known pose."""

from __future__ import annotations

import numpy as np

from frontend.geometry_utils import adjoint, inverse_pose, pose_from_rt, transform_information
from frontend.pnp import pose_information, solve_pnp

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def _exp(xi: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return pose_from_rt(Rotation.from_rotvec(xi[:3]).as_matrix(), xi[3:])


def _scene(rng, n=200):
    T_ref_curr = pose_from_rt(_exp(np.array([0.02, -0.05, 0.01, 0, 0, 0]))[:3, :3], [0.3, -0.1, 0.8])
    pc = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(-3, 3, n), rng.uniform(4, 20, n)])
    X = (T_ref_curr[:3, :3] @ pc.T).T + T_ref_curr[:3, 3]  # points in the reference frame
    uv = pc[:, :2] / pc[:, 2:] * 500 + [320, 240]
    return T_ref_curr, X, uv, pc


def test_pnp_recovers_exact_pose(rng):
    T, X, uv, _ = _scene(rng)
    r = solve_pnp(X, uv, K)
    assert r.ok and len(r.inliers) == len(X)
    assert np.abs(r.T_ref_curr - T).max() < 1e-6
    assert r.rms_px < 1e-6


def test_pnp_rejects_outliers_and_noise(rng):
    T, X, uv, _ = _scene(rng, 300)
    uv = uv + rng.normal(0, 0.3, uv.shape)
    bad = rng.choice(len(uv), 60, replace=False)
    uv[bad] += rng.uniform(20, 80, (60, 2))
    r = solve_pnp(X, uv, K, reproj_px=2.0)
    assert r.ok
    assert len(set(bad) & set(r.inliers.tolist())) == 0
    assert np.linalg.norm(r.T_ref_curr[:3, 3] - T[:3, 3]) < 0.02
    assert 0.2 < r.rms_px < 0.45  # the injected per-axis noise is 0.3 px


def test_pnp_too_few_points_fails(rng):
    T, X, uv, _ = _scene(rng, 5)
    r = solve_pnp(X, uv, K)
    assert not r.ok and np.all(r.information == 0)


def test_information_matches_numeric_jacobian(rng):
    T, X, uv, pc = _scene(rng, 50)
    info = pose_information(pc, K, sigma_px=1.0)
    # Numeric J of pixels w.r.t. the right perturbation T * Exp(xi).
    def pix(xi):
        Tc = T @ _exp(xi)
        p = (inverse_pose(Tc)[:3, :3] @ X.T).T + inverse_pose(Tc)[:3, 3]
        return (p[:, :2] / p[:, 2:] * 500).ravel()
    J = np.zeros((len(X) * 2, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-6
        J[:, k] = (pix(d) - pix(-d)) / 2e-6
    assert np.allclose(info, J.T @ J, rtol=1e-4, atol=1e-3 * np.abs(info).max())


def test_depth_uncertainty_lowers_information(rng):
    T, X, _, pc = _scene(rng, 100)
    a = pose_information(pc, K, 1.0)
    dirs = (inverse_pose(T)[:3, :3] @ (X / X[:, 2:]).T).T  # rays of the reference camera
    b = pose_information(pc, K, 1.0, depth_sigma=0.05 * X[:, 2] ** 2, depth_dirs=dirs)
    assert np.all(np.linalg.eigvalsh(a - b) > -1e-9 * np.abs(a).max())  # b <= a (PSD difference)
    assert np.trace(b) < np.trace(a)


def test_adjoint_conjugation(rng):
    A = _exp(np.array([0.1, 0.2, -0.3, 1.0, 2.0, 3.0]))
    xi = 1e-4 * np.array([1.0, -2.0, 3.0, 1.0, 0.5, -2.0])
    lhs = A @ _exp(xi) @ inverse_pose(A)
    assert np.abs(lhs - _exp(adjoint(A) @ xi)).max() < 1e-6  # agree to first order (the rest is O(|xi|^2 |t|))
    info = np.diag(rng.uniform(1, 10, 6))
    back = transform_information(transform_information(info, A), inverse_pose(A))
    assert np.allclose(back, info)
