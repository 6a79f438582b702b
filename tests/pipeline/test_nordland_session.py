"""Nordland winter localized in the summer map with GPS-derived odometry (real images); slow:
the whole 728 km route, 3,576 frames per season.

The default DeepSeqSLAM recipe (512 units, slots window layout, imprinted, 8 augmented
reference copies) names the right place (+-20 frames) for about 60 % of the winter frames (PR-AUC
0.58 end to end). The odometry-only ATE is ~0 here: the GPS odometry of every season is derived
from the one per-frame track that is also the ground truth, so it is not a baseline to beat; the
session is scored on its place matches and relocalizations instead."""

import pytest

from conftest import shared_path


@pytest.mark.slow
def test_nordland_winter_in_summer_gps_odometry(tmp_path):
    from slam.pipeline import load_session_config, run_session
    from slam.pipeline.presets import preset_for

    root = shared_path("nordland")
    q, r = f"nordland:{root / 'winter'}", f"nordland:{root / 'summer'}"
    name, preset = preset_for(q)
    cfg = load_session_config(None, {"odometry": {"source": "gps"}, "output": {"root": str(tmp_path), "plots": False}},
                              preset, name)
    res = run_session(q, r, cfg, output=tmp_path / "run")
    m = res.metrics
    assert m["frames"] == 3576
    assert m["place_recognition"] == "deepseqslam"
    assert m["pr_auc"] > 0.35, m["pr_auc"]  # the old 128-unit recipe: 0.036
    assert m["accepted_matches_precision"] > 0.9  # the gates keep the wrong matches out
    assert m["relocalizations"] >= 1
    r10 = m["reloc_at_radius"]["10m_20deg"]
    assert r10["recall"] > 0.3 and r10["precision"] > 0.75, r10
