"""End to end on a short synthetic pair: map synthetic-day, localize synthetic-night in it.

300 frames at 192x144 (about a minute on two cores). The properties that matter: the fused
trajectory (map frame, no alignment) beats the se3-aligned odometry chain by 2x, the system
relocalizes early and mostly correctly, the outputs exist, and a second run resumes the map.
"""

import json

import numpy as np
import pytest

from slam.pipeline import build_map, default_map_dir, load_session_config, run_session
from slam.pipeline.presets import preset_for


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    name, preset = preset_for("synthetic-night")
    cfg = load_session_config(None, {"output": {"root": str(root)}, "session": {
        "dataset_options": {"frames": 300, "width": 192, "height": 144}}}, preset, name)
    res = run_session("synthetic-night", None, cfg, output=root / "run")
    return res, cfg, root


def test_fused_beats_odometry_and_relocalizes(session):
    res, _, _ = session
    m = res.metrics
    assert res.reference == "synthetic-day"
    assert m["frames"] == 300
    assert m["ate_rmse_m"] <= 0.5 * m["ate_rmse_odometry_only_m"], m
    assert m["reloc_recall"] >= 0.45, m
    assert m["reloc_precision"] >= 0.8, m
    assert m["time_to_first_reloc_frames"] is not None and m["time_to_first_reloc_frames"] < 60
    assert 0.3 < m["pr_auc"] <= 1.0
    assert "ground truth" not in m["position_input"] or m["place_recognition"] != "deepseqslam"


def test_outputs_written(session):
    res, _, _ = session
    d = res.run_dir
    for f in ("trajectory.tum", "trajectory.kitti", "place_matches.csv", "metrics.json", "config.yaml", "map.json",
              "report.html", "plots/trajectory.png", "plots/errors.png", "plots/pr_curve.png", "plots/score_matrix.png"):
        assert (d / f).exists(), f
    m = json.loads((d / "metrics.json").read_text())
    for k in ("ate_rmse_m", "ate_rmse_odometry_only_m", "odometry_align", "reloc_recall", "reloc_precision", "pr_auc",
              "time_to_first_reloc_frames", "frames", "seconds", "fps", "position_input", "odometry",
              "place_recognition", "descriptor", "ds"):
        assert k in m, k
    rows = (d / "trajectory.tum").read_text().splitlines()
    assert len([r for r in rows if not r.startswith("#")]) == 300
    html = (d / "report.html").read_text()
    assert "data:image/png;base64," in html and "ate_rmse_m" in html
    assert "session:" in (d / "config.yaml").read_text()


def test_map_resumes(session):
    _, cfg, root = session
    again = build_map("synthetic-day", cfg, default_map_dir(cfg, "synthetic-day"))
    assert again.stages_run == []  # every stage's marker matched: nothing recomputed
