"""Nordland winter localized in the summer map with GPS-derived odometry (real images); slow:
the whole 728 km route, 3,576 frames per season."""

import pytest

from conftest import shared_path


@pytest.mark.slow
def test_nordland_winter_in_summer_gps_odometry(tmp_path):
    from slam.pipeline import load_session_config, run_session
    from slam.pipeline.presets import preset_for

    root = shared_path("nordland")
    q, r = f"nordland:{root / 'winter'}", f"nordland:{root / 'summer'}"
    name, preset = preset_for(q)
    cfg = load_session_config(None, {"odometry": {"source": "gps"}, "place_recognition": {"method": "seqslam"},
                                     "output": {"root": str(tmp_path), "plots": False}}, preset, name)
    res = run_session(q, r, cfg, output=tmp_path / "run")
    m = res.metrics
    assert m["frames"] == 3576
    assert m["reloc_recall"] is not None and m["reloc_precision"] is not None
    assert m["pr_auc"] is not None and m["pr_auc"] > 0.05
    assert m["ate_rmse_m"] < m["ate_rmse_odometry_only_m"]
