"""Session gates from the data's own scale: the same config gives a kitchen and a street different gates."""

from pathlib import Path

import numpy as np
import pytest

from slam.pipeline.scale import (ANGLE_KEY, FALLBACK_MAX_ANGLE_DEG, FACTORS, SceneScale, measure_scale, place_spacing,
                                 resolve_scale, turn_over_travel, unresolved)
from slam.pipeline.settings import load_session_config

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


def test_same_config_different_scales_give_different_gates():
    cfg = load_session_config(None)
    assert set(unresolved(cfg)) == {*FACTORS, ANGLE_KEY}
    street, d1 = resolve_scale(cfg, SceneScale(8.23, 2.76, "depth image", turn_deg=25.3))
    kitchen, d2 = resolve_scale(cfg, SceneScale(1.85, 0.013, "depth image", turn_deg=41.9))
    assert not unresolved(street) and not unresolved(kitchen)
    # the town keeps the settings it was tuned at (2 m, 6 m, 4 m, 5 m), to rounding
    assert abs(street.session.relocalization.consistency_m - 2.0) < 0.1 and abs(street.session.tracking.gate_m - 6.0) < 0.2
    assert abs(street.session.tracking.claim_sigma_m - 4.0) < 0.2 and abs(street.session.evaluation.place_tolerance_m - 5.0) < 0.1
    for key in FACTORS:
        assert d1[key] / d2[key] == pytest.approx(8.23 / 1.85, rel=1e-3), key
    assert kitchen.session.evaluation.place_tolerance_m < 1.2 and kitchen.slam.backend.place_position_sigma_m < 1.2
    # how differently two views that close may face: what the platform turns over that travel
    assert (street.session.verification.max_angle_deg, kitchen.session.verification.max_angle_deg) == (25.3, 41.9)
    assert resolve_scale(cfg, SceneScale(8.23, 2.76, "depth image"))[0].session.verification.max_angle_deg == FALLBACK_MAX_ANGLE_DEG


def test_turn_over_travel_of_a_circle_and_a_line():
    """A circle of radius 10 m turns 1 rad per 10 m travelled; a straight line does not turn."""
    a = np.linspace(0, 2 * np.pi, 721)
    circle = np.repeat(np.eye(4)[None], len(a), axis=0)
    circle[:, 0, 3], circle[:, 1, 3] = 10 * np.cos(a), 10 * np.sin(a)
    circle[:, 0, 0] = circle[:, 1, 1] = np.cos(a)
    circle[:, 0, 1], circle[:, 1, 0] = -np.sin(a), np.sin(a)
    assert turn_over_travel(circle, 5.0) == pytest.approx(np.degrees(0.5), abs=0.6)  # to one 0.5 deg step
    line = np.repeat(np.eye(4)[None], 50, axis=0)
    line[:, 0, 3] = np.arange(50)
    assert turn_over_travel(line, 5.0) == pytest.approx(0.0, abs=1e-9)
    assert turn_over_travel(line, 100.0) is None  # never travels that far


def test_without_measured_depth_no_match_is_skipped():
    from slam.pipeline.scale import NO_DEPTH

    cfg, derived = resolve_scale(load_session_config(None), SceneScale(720.0, 240.0, NO_DEPTH))
    assert cfg.session.tracking.appearance_spacing_m == 0.0 and cfg.session.tracking.gate_m == pytest.approx(540.0)


def test_explicit_values_win():
    cfg = load_session_config(None, {"session": {"tracking": {"gate_m": 42.0}}, "backend": {"place_position_sigma_m": 7.0}})
    out, derived = resolve_scale(cfg, SceneScale(1.0, 0.1, "depth image"))
    assert out.session.tracking.gate_m == 42.0 and out.slam.backend.place_position_sigma_m == 7.0
    assert "session.tracking.gate_m" not in derived and "session.relocalization.consistency_m" in derived


def test_measured_from_the_town_depth():
    from slam.datasets.registry import open_sequence

    ds = open_sequence("synthetic-day", width=128, height=96, frames=40, lidar=False)
    poses = np.stack([ds[i].gt_pose for i in range(len(ds))])
    sc = measure_scale(ds, poses)
    assert sc.depth_source == "depth image" and 4.0 < sc.scene_depth_m < 15.0
    assert abs(sc.place_spacing_m - place_spacing(poses)) < 1e-12 and 1.0 < sc.place_spacing_m < 5.0


@pytest.mark.skipif(not (DATA / "7scenes-redkitchen").exists(), reason="../shared/data/7scenes-redkitchen is absent")
def test_measured_from_an_indoor_rgbd_sequence():
    from slam.datasets.registry import open_sequence

    ds = open_sequence(f"7scenes:{DATA / '7scenes-redkitchen'}")
    poses = np.stack([ds[i].gt_pose for i in range(0, len(ds), 5)])
    sc = measure_scale(ds, poses)
    assert sc.depth_source == "depth image" and 1.0 < sc.scene_depth_m < 3.0  # a kitchen, not a street
    cfg, _ = resolve_scale(load_session_config(None), sc)
    assert cfg.session.relocalization.consistency_m < 1.0 and cfg.session.tracking.gate_m < 2.0


def test_reloc_radii_follow_the_tolerance_and_keep_the_fixed_ones():
    from slam.pipeline.results import reloc_radii

    main, others = reloc_radii(1.12)
    assert main == (1.12, 10.0)
    assert (0.224, 5.0) in others and (2.24, 20.0) in others
    assert {(5.0, 10.0), (1.0, 5.0), (2.0, 5.0), (10.0, 20.0)} <= set(others)
    main5, others5 = reloc_radii(5.0)
    assert main5 == (5.0, 10.0) and sorted(others5) == [(0.3, 15.0), (1.0, 5.0), (2.0, 5.0), (10.0, 20.0)]


def _planar_route(yaw_rates: np.ndarray, step: float = 1.0) -> np.ndarray:
    """(N, 4, 4) poses of a vehicle moving ``step`` m per frame with the given yaw rate per frame."""
    from scipy.spatial.transform import Rotation

    poses = [np.eye(4)]
    for w in yaw_rates:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0, 0, w]).as_matrix()
        T[:3, 3] = [step, 0, 0]
        poses.append(poses[-1] @ T)
    return np.stack(poses)


def test_constant_velocity_gap_errors_follow_the_motion():
    """Straight driving: the guess is exact; a turn that starts during the gap: the heading error
    grows with every guessed step of it, and a route with sharper turns gives larger gap errors."""
    from slam.pipeline.scale import constant_velocity_errors

    straight = _planar_route(np.zeros(60))
    r, t = constant_velocity_errors(straight, steps=5)
    assert max(r) < 1e-9 and max(t) < 1e-9
    # one 90-degree corner over 10 frames in 60: guessing straight into it misses n x the rate
    rates = np.zeros(60)
    rates[30:40] = np.radians(9.0)
    r, _ = constant_velocity_errors(_planar_route(rates), steps=5, q=100.0)
    assert r[0] == pytest.approx(np.radians(9.0), rel=1e-4)
    assert r[3] == pytest.approx(np.radians(9.0) * 4, rel=1e-4)  # 4 guessed steps of a 9 deg/frame turn
    assert all(np.diff(r) >= 0)
    sharper = rates * 2
    r2, _ = constant_velocity_errors(_planar_route(sharper), steps=5, q=100.0)
    assert r2[2] == pytest.approx(2 * r[2], rel=1e-4)
    # steps the source failed do not count as measured motion
    ok = np.ones(61, bool)
    ok[25:45] = False
    r3, _ = constant_velocity_errors(_planar_route(rates), ok, steps=5, q=100.0)
    assert max(r3) < 1e-9


def test_gap_errors_become_the_fallback_of_a_session(tmp_path):
    sc = SceneScale(8.0, 2.7, "stereo", (0.01, 0.03), (0.2, 0.5))
    cfg, derived = resolve_scale(load_session_config(None), sc)
    assert cfg.session.loss.fallback_gap_rot_rad == [0.01, 0.03] and cfg.session.loss.fallback_gap_trans_m == [0.2, 0.5]
    assert derived["session.loss.fallback_gap_rot_rad"] == [0.01, 0.03]
    # an explicit gap model in the config wins
    cfg2, _ = resolve_scale(load_session_config(None, {"session": {"loss": {"fallback_gap_rot_rad": [0.5]}}}), sc)
    assert cfg2.session.loss.fallback_gap_rot_rad == [0.5]
    # scale.json round trip keeps them; an old scale.json without them is measured again
    from slam.pipeline.scale import load_scale, save_scale

    save_scale(tmp_path, sc)
    assert load_scale(tmp_path) == sc
    (tmp_path / "scale.json").write_text('{"scene_depth_m": 8.0, "place_spacing_m": 2.7, "depth_source": "stereo"}')
    assert load_scale(tmp_path) is None


def test_turn_over_travel_counts_only_stretches_of_good_steps():
    """A failed step's guessed rotation is no measurement: a 90 deg jump on a failed step of a
    straight line is left out; the same jump on a good step is the turn."""
    line = np.repeat(np.eye(4)[None], 50, axis=0)
    line[:, 0, 3] = np.arange(50)
    line[25:, :2, :2] = [[0.0, -1.0], [1.0, 0.0]]  # a 90 deg turn between poses 24 and 25
    ok = np.ones(50, bool)
    assert turn_over_travel(line, 3.0, ok) > 45.0  # 3 of the 47 stretches turn 90 deg: the 95th percentile sees it
    ok[25] = False
    assert turn_over_travel(line, 3.0, ok) == pytest.approx(0.0, abs=1e-9)
