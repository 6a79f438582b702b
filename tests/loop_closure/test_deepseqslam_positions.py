"""Position input modes (slam.positions) and the window features DeepSeqSLAM builds from them."""

from __future__ import annotations

import numpy as np
import pytest

from loop_closure.deepseqslam.windows import PositionNormalizer, jittered_windows, relative_to_window, window_indices
from slam.errors import ConfigError
from slam.positions import make_positions, parse_mode, simulate_odometry


def _track(n: int = 400, seed: int = 0) -> np.ndarray:
    """(n, 2) a curvy route, ~240 m a step (Nordland's frame spacing)."""
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.normal(0, 0.05, n))
    step = rng.uniform(150, 300, n)
    return np.cumsum(np.stack([step * np.cos(heading), step * np.sin(heading)], 1), axis=0)


def _rotate(xy: np.ndarray, ang: float) -> np.ndarray:
    c, s = np.cos(ang), np.sin(ang)
    return xy @ np.array([[c, s], [-s, c]])


def test_parse_mode():
    assert parse_mode("gt") == ("gt", 0.0)
    assert parse_mode("gps:20") == ("gps", 20.0)
    assert parse_mode("none") == ("none", 0.0)
    for bad in ("gps", "gps:x", "gps:-1", "lidar", "odometry:3", "none:map"):
        with pytest.raises(ConfigError):
            parse_mode(bad)


def test_odometry_map_mode_is_odometry_plus_the_route_filter():
    from slam.errors import ConfigError as CE
    from slam.pipeline.placemodel import position_frame
    from slam.positions import uses_route

    assert parse_mode("odometry:map") == ("odometry", 0.0)
    assert uses_route("odometry:map") and not uses_route("odometry") and not uses_route("gps:5")
    xy = _track(300)
    plain, route = make_positions("odometry", xy=xy, seed=3), make_positions("odometry:map", xy=xy, seed=3)
    np.testing.assert_array_equal(plain.positions, route.positions)  # the same simulated odometry
    assert route.route and not plain.route and route.frame == "relative"
    assert route.label == "odometry:map" and plain.label == "odometry"
    assert make_positions("odometry:map", odometry_xy=xy).route
    # slam run tracks in the map frame with its own backend: the mode is refused there, by name
    with pytest.raises(CE, match="odometry:map"):
        position_frame("odometry:map")
    assert position_frame("odometry") == "relative"


def test_gps_noise_has_the_requested_std_and_is_seeded():
    xy = _track(5000)
    p = make_positions("gps:20", xy=xy, seed=4)
    err = p.positions - xy
    assert p.frame == "absolute" and p.label == "gps:20"
    assert abs(err.std() - 20.0) < 0.6 and abs(err.mean()) < 1.0
    np.testing.assert_array_equal(p.positions, make_positions("gps:20", xy=xy, seed=4).positions)
    assert not np.array_equal(p.positions, make_positions("gps:20", xy=xy, seed=5).positions)
    np.testing.assert_array_equal(make_positions("gt", xy=xy).positions, xy)
    assert make_positions("none", xy=xy).positions is None


def test_odometry_never_leaks_absolute_position_or_heading():
    xy = _track()
    moved = _rotate(xy, 1.1) + np.array([3.0e5, -7.0e6])  # another place and orientation on earth
    a = make_positions("odometry", xy=xy, seed=9)
    b = make_positions("odometry", xy=moved, seed=9)
    assert a.frame == "relative"
    np.testing.assert_allclose(a.positions[0], 0.0)
    # The dead-reckoned path depends only on relative motion: identical for the moved track.
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-6)
    # And the features a recognizer sees are window-relative: invariant to any rigid motion.
    norm = PositionNormalizer("relative", 1000.0)
    idx = window_indices(len(xy), 10)
    fa = norm(a.positions[idx])
    fb = norm((_rotate(a.positions, -0.4) + 123.0)[idx])
    np.testing.assert_allclose(fa, fb, atol=1e-6)
    np.testing.assert_allclose(fa[:, 0], 0.0, atol=1e-9)  # every window starts at its origin


def test_odometry_drifts_but_keeps_local_motion():
    xy = _track(2000)
    odo = simulate_odometry(xy, seed=1)
    true_w = relative_to_window(xy[window_indices(len(xy), 10)])
    odo_w = relative_to_window(odo[window_indices(len(xy), 10)])
    local = np.abs(odo_w - true_w).max(axis=(1, 2))
    # Over a window (~2 km) the error stays small against the window's extent...
    assert np.median(local) < 0.05 * 2000
    # ... but the full path drifts away from the truth (it is odometry, not GPS).
    t_heading = np.arctan2(*(xy[1] - xy[0])[::-1])
    aligned = _rotate(odo, -t_heading) + xy[0]
    assert np.linalg.norm(aligned[-1] - xy[-1]) > 500.0


def test_absolute_normalisation_scales_the_reference_to_plus_minus_scale():
    xy = _track()
    norm = PositionNormalizer("absolute", 1.0).fit(xy)
    f = norm(xy[None])
    np.testing.assert_allclose(f.min(axis=1), -1.0, atol=1e-6)
    np.testing.assert_allclose(f.max(axis=1), 1.0, atol=1e-6)
    back = PositionNormalizer.from_json(norm.to_json())
    np.testing.assert_array_equal(back(xy[None]), f)


def test_jittered_windows_end_at_the_target_and_go_back_in_time():
    rng = np.random.default_rng(0)
    end = rng.integers(20, 100, 500)
    w = jittered_windows(end, 6, rng, 100, max_skip=1)
    assert np.array_equal(w[:, -1], end)
    assert np.all(np.diff(w, axis=1) >= 0) and np.all(np.diff(w, axis=1) <= 2)
    assert np.any(np.diff(w, axis=1) != 1)
    np.testing.assert_array_equal(jittered_windows(end, 6, rng, 100, 0), window_indices(100, 6, end))


def test_odometry_motion_term_names_places_when_appearance_cannot():
    """Aliased appearance (every place looks alike, as in a tunnel: one descriptor plus noise),
    odometry drifting in its own frame: the window-shape term names the place. The LSTM alone
    does less well: its window state holds the relative path beside the (uncentred, so nearly
    constant) appearance, one slot per frame."""
    pytest.importorskip("torch")
    from loop_closure.deepseqslam import DeepSeqSLAM

    xy = _track(300, seed=3)
    rng = np.random.default_rng(0)
    ref_desc, qry_desc = (rng.normal(size=32) + 0.01 * rng.normal(size=(2, 300, 32))).astype(np.float32)
    ref_odo = simulate_odometry(xy, seed=1)
    qry_odo = _rotate(simulate_odometry(xy, seed=2), 1.0) + 5000.0  # another odometry frame
    hits = {}
    for sigma in (0.0, 5.0, "auto"):
        m = DeepSeqSLAM(ds=10, hidden=512, whiten=None, position_frame="relative", motion_sigma_m=sigma)
        m.fit(ref_desc, ref_odo)
        top = m.match_topk(qry_desc, qry_odo, k=1)
        hits[sigma] = float(np.mean(np.abs(top.idx[10:, 0] - np.arange(10, 300)) <= 2))
        if sigma:
            scores = m.match(qry_desc, qry_odo)  # the full matrix agrees with the streamed top-1
            np.testing.assert_array_equal(scores.argmax(axis=1), top.idx[:, 0])
    # auto is calibrated per query, so pure-noise appearance logits still compete with it
    assert hits[5.0] >= 0.85 and hits["auto"] >= 0.75, hits
    assert hits[0.0] < hits[5.0], hits


def test_motion_term_survives_save_load_and_needs_relative_positions(tmp_path):
    pytest.importorskip("torch")
    from loop_closure.deepseqslam import DeepSeqSLAM

    xy = _track(60, seed=4)
    desc = np.random.default_rng(1).normal(size=(60, 16)).astype(np.float32)
    m = DeepSeqSLAM(ds=5, hidden=32, whiten=None, position_frame="relative")
    assert m.settings.motion_sigma_m == 10.0  # on by default for odometry positions
    m.fit(desc, xy)
    m.save(tmp_path / "m.pt")
    back = DeepSeqSLAM.load(tmp_path / "m.pt")
    np.testing.assert_allclose(back.match(desc, xy), m.match(desc, xy), rtol=1e-5, atol=1e-7)
    assert DeepSeqSLAM(ds=5, hidden=32, whiten=None).settings.motion_sigma_m == 0.0
    for bad in ({"position_frame": "absolute", "motion_sigma_m": 5.0}, {"position_frame": "relative", "motion_sigma_m": -1.0},
                {"position_frame": "relative", "motion_sigma_m": "loose"}):
        with pytest.raises(ValueError, match="motion_sigma_m"):
            DeepSeqSLAM(ds=5, **bad)


def test_motion_term_skips_windows_clipped_at_the_start_and_settings_are_validated():
    """A query starting mid-route: its first ds-1 windows repeat frame 0 (a 'standing' path) and
    must not be pulled to the reference's own clipped start windows by the motion term."""
    pytest.importorskip("torch")
    from loop_closure.base import QueryWindow
    from loop_closure.deepseqslam import DeepSeqSLAM

    xy = _track(200, seed=5)
    desc = np.random.default_rng(2).normal(size=(200, 16)).astype(np.float32)
    m = DeepSeqSLAM(ds=8, hidden=64, whiten=None, position_frame="relative", motion_sigma_m="auto")
    m.fit(desc, xy)
    q = slice(100, 110)
    qdesc = np.random.default_rng(3).normal(size=(10, 16)).astype(np.float32)  # appearance changed
    with_motion = m.match(qdesc, xy[q])
    m.settings.motion_sigma_m = 0.0
    without = m.match(qdesc, xy[q])
    np.testing.assert_allclose(with_motion[:7], without[:7], rtol=1e-5, atol=1e-7)  # clipped: no term
    assert np.abs(with_motion[7:] - without[7:]).max() > 0.1  # full windows: the term acts
    assert np.array_equal(with_motion[7:].argmax(axis=1), np.arange(107, 110))
    m.settings.motion_sigma_m = "auto"
    short = m.query(QueryWindow(desc[100:103], xy[100:103], 102))  # padded window: no motion term
    m.settings.motion_sigma_m = 0.0
    assert short == m.query(QueryWindow(desc[100:103], xy[100:103], 102))
    for bad in ({"position_frame": "relative", "motion_sigma_m": True},
                {"position_frame": "relative", "motion_sigma_m": float("nan")}):
        with pytest.raises(ValueError):
            DeepSeqSLAM(ds=8, hidden=64, **bad)
