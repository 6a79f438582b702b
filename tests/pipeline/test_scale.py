"""Session gates from the data's own scale: the same config gives a kitchen and a street different gates."""

from pathlib import Path

import numpy as np
import pytest

from slam.pipeline.scale import FACTORS, SceneScale, measure_scale, place_spacing, resolve_scale, unresolved
from slam.pipeline.settings import load_session_config

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


def test_same_config_different_scales_give_different_gates():
    cfg = load_session_config(None)
    assert set(unresolved(cfg)) == set(FACTORS)
    street, d1 = resolve_scale(cfg, SceneScale(8.23, 2.76, "depth image"))
    kitchen, d2 = resolve_scale(cfg, SceneScale(1.85, 0.013, "depth image"))
    assert not unresolved(street) and not unresolved(kitchen)
    # the town keeps the settings it was tuned at (2 m, 6 m, 4 m, 5 m), to rounding
    assert abs(street.session.consistency_m - 2.0) < 0.1 and abs(street.session.gate_m - 6.0) < 0.2
    assert abs(street.session.claim_sigma_m - 4.0) < 0.2 and abs(street.session.place_tolerance_m - 5.0) < 0.1
    for key in FACTORS:
        assert d1[key] / d2[key] == pytest.approx(8.23 / 1.85, rel=1e-3), key
    assert kitchen.session.place_tolerance_m < 1.2 and kitchen.slam.backend.place_position_sigma_m < 1.2


def test_without_measured_depth_no_match_is_skipped():
    from slam.pipeline.scale import NO_DEPTH

    cfg, derived = resolve_scale(load_session_config(None), SceneScale(720.0, 240.0, NO_DEPTH))
    assert cfg.session.appearance_spacing_m == 0.0 and cfg.session.gate_m == pytest.approx(540.0)


def test_explicit_values_win():
    cfg = load_session_config(None, {"session": {"gate_m": 42.0}, "backend": {"place_position_sigma_m": 7.0}})
    out, derived = resolve_scale(cfg, SceneScale(1.0, 0.1, "depth image"))
    assert out.session.gate_m == 42.0 and out.slam.backend.place_position_sigma_m == 7.0
    assert "session.gate_m" not in derived and "session.consistency_m" in derived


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
    assert cfg.session.consistency_m < 1.0 and cfg.session.gate_m < 2.0


def test_reloc_radii_follow_the_tolerance_and_keep_the_fixed_ones():
    from slam.pipeline.results import reloc_radii

    main, others = reloc_radii(1.12)
    assert main == (1.12, 10.0)
    assert (0.224, 5.0) in others and (2.24, 20.0) in others
    assert {(5.0, 10.0), (1.0, 5.0), (2.0, 5.0), (10.0, 20.0)} <= set(others)
    assert reloc_radii(5.0) == ((5.0, 10.0), ((1.0, 5.0), (2.0, 5.0), (10.0, 20.0)))
