"""A scale-free (monocular) chain put in metres by GPS fixes: the windowed similarity fit, the
step's information in the new units, and the session's causal estimate."""

from __future__ import annotations

import numpy as np
import pytest

from slam.pipeline.metric_scale import OnlineScale, scaled_step, similarity_scale, window_scales


def _route(n: int = 400, step_m: float = 2.2, seed: int = 0):
    """A planar drive (x, y ground plane, z up) with turns: true positions (n, 3) and a monocular
    chain of the same motion in its own first-frame axes (rotated), whose units shrink 5x."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.03, n)) + 0.4 * np.sin(np.arange(n) / 40.0)
    steps = step_m * np.stack([np.cos(yaw), np.sin(yaw), np.zeros(n)], 1)
    steps[0] = 0
    true = np.cumsum(steps, 0)
    units = np.exp(np.linspace(0.0, np.log(0.2), n))  # chain units per metre: 1 -> 0.2
    R = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # the chain's axes: camera-like, y down
    chain = np.cumsum((steps * units[:, None]) @ R.T, 0)
    return true, chain, units


def test_similarity_scale_recovers_a_known_scale_in_3d():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(30, 3)) * [20, 1, 20]
    Rz = np.array([[0.6, -0.8, 0], [0.8, 0.6, 0], [0, 0, 1]])
    b = 3.7 * a @ Rz.T + [5, -2, 1] + rng.normal(0, 0.05, a.shape)
    s, rel = similarity_scale(a, b)
    assert s == pytest.approx(3.7, rel=2e-3)
    assert 0 < rel < 0.01
    # a straight line (rank 1) still fixes the scale
    line = np.outer(np.arange(10.0), [1.0, 0.0, 0.0])
    assert similarity_scale(line, 2.5 * line @ Rz.T)[0] == pytest.approx(2.5, rel=1e-9)


def test_window_scales_follow_a_drifting_scale_from_noisy_fixes():
    true, chain, units = _route()
    rng = np.random.default_rng(2)
    ff = np.arange(0, len(true), 4)  # 1 Hz fixes at 4 frames/s
    fixes = true[ff] + rng.normal(0, 2.0, (len(ff), 3))
    for causal in (False, True):
        fit = window_scales(chain, ff, fixes, 2.0, causal=causal)
        # metres per chain unit = 1 / units
        ratio = fit.scale[1:] * units[1:]
        # unbiased, and each frame's scale within ~3 fixes' noise over a span of 5 sigma
        assert abs(np.median(ratio) - 1.0) < 0.05, causal
        assert np.median(np.abs(ratio - 1.0)) < 0.2, causal
        assert np.all(np.isfinite(fit.scale))
        # the raw chain is 5x off by the end: the fit is what makes the steps metric
        assert abs(np.median(1.0 / units[1:]) - 1.0) > 1.0
    # the window follows the fixes' noise: a noisier GPS needs more fixes for the same span
    quiet = window_scales(chain, ff, fixes, 1.0)
    loud = window_scales(chain, ff, fixes, 6.0)
    assert np.median(loud.fixes) > np.median(quiet.fixes)


def test_scaled_step_transforms_the_information_and_adds_the_scale_sigma():
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]  # 0.5 chain units forward
    info = np.diag([1e4] * 3 + [400.0] * 3)  # 5 cm in chain units
    out, inf_m = scaled_step(T, info, 4.0, 0.02, min_rel_sigma=0.1)
    assert out[2, 3] == pytest.approx(2.0)
    cov = np.linalg.inv(inf_m)
    # along the step: (4 x 5 cm)^2 plus (10 % of the 2 m step)^2; across it only the first
    assert cov[5, 5] == pytest.approx(0.2 ** 2 + 0.2 ** 2, rel=1e-6)
    assert cov[3, 3] == pytest.approx(0.2 ** 2, rel=1e-6)
    assert cov[0, 0] == pytest.approx(1e-4, rel=1e-6)  # rotation untouched
    z, zi = scaled_step(T, np.zeros((6, 6)), 4.0, 0.02)
    assert not np.any(zi) and z[2, 3] == pytest.approx(2.0)  # a failed step stays a gap


def test_online_scale_waits_for_a_window_then_gives_metres():
    true, chain, units = _route(200)
    rng = np.random.default_rng(3)

    class Fix:
        def __init__(self, p):
            self.position = p

    gps = {k: Fix(true[k] + rng.normal(0, 2.0, 3)) for k in range(0, 200, 4)}
    sc = OnlineScale(2.0, gps)
    out, none_before = [], 0
    for k in range(1, 200):
        T = np.eye(4)
        T[:3, 3] = chain[k] - chain[k - 1]
        r = sc.step(k, T, np.eye(6))
        if r is None:
            none_before += 1
            assert not out, "once known, the scale stays known"
            continue
        out.append(np.linalg.norm(r[0][:3, 3]) / np.linalg.norm(true[k] - true[k - 1]))
    assert 0 < none_before < 20  # ~10 sigma of travel (20 m at 2.2 m a frame) before the first fit
    assert abs(np.median(out) - 1.0) < 0.12
    # its 50 fixes (past the arrays' first growth) are what it was given, the chain at each
    assert sc.n == 50 and np.array_equal(sc.ff, np.arange(0, 200, 4))
    np.testing.assert_array_equal(sc.G, np.stack([gps[k].position for k in range(0, 200, 4)]))
    np.testing.assert_allclose(sc.Pf, chain[0:200:4] - chain[0], atol=1e-9)


def test_online_scale_sigma_grows_with_its_own_innovations():
    """A chain whose units decay steadily fits each short window well (small residual), but the
    causal fit lags the decay: consecutive fits disagree, and the sigma follows that
    disagreement. With steady units the sigma is the fit's own."""
    from slam.pipeline.metric_scale import scale_at

    n = 240
    true = np.stack([2.2 * np.arange(n), 0.01 * np.arange(n) ** 2, np.zeros(n)], 1)

    class Fix:
        def __init__(self, p):
            self.position = p

    for decay, expect_innovation in ((np.log(0.1), True), (0.0, False)):
        units = np.exp(np.linspace(0.0, decay, n))
        chain = np.cumsum(np.r_[np.zeros((1, 3)), np.diff(true, axis=0) * units[1:, None]], 0)
        fixes = {k: Fix(true[k]) for k in range(0, n, 4)}
        sc = OnlineScale(1.0, fixes)
        for k in range(1, 201):
            T = np.eye(4)
            T[:3, 3] = chain[k] - chain[k - 1]
            sc.step(k, T, np.eye(6))
        ff = np.array(sorted(fixes))
        own = scale_at(200, chain[ff[ff <= 200]], ff[ff <= 200], np.stack([fixes[k].position for k in ff[ff <= 200]]), 5.0, True)[1]
        if expect_innovation:
            assert sc.rel > 3.0 * own and sc.rel > 0.03, (sc.rel, own)
        else:
            assert sc.rel == pytest.approx(own, abs=1e-9)


def test_online_scale_refuses_a_step_the_vehicle_cannot_have_made():
    class Fix:
        def __init__(self, p):
            self.position = p

    true = np.stack([2.0 * np.arange(100), np.zeros(100), np.zeros(100)], 1)
    sc = OnlineScale(1.0, {k: Fix(true[k]) for k in range(0, 100, 4)})
    got = []
    for k in range(1, 60):
        T = np.eye(4)
        T[:3, 3] = 0.5 * (true[k] - true[k - 1])
        got.append(sc.step(k, T, np.eye(6)))
    first = next(i for i, g in enumerate(got) if g is not None)
    assert first == 7 and all(g is not None for g in got[first:])  # from frame 8: three fixes span 5 m
    assert got[-1][0][0, 3] == pytest.approx(2.0)
    T = np.eye(4)
    T[0, 3] = 50.0  # 100 m at the fitted scale: 50 frames of travel in one
    assert sc.step(60, T, np.eye(6)) is None
