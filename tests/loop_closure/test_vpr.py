"""`slam vpr` end to end on the first Nordland frames, and its ground-truth rules."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from conftest import SHARED_DATA, shared_path  # noqa: E402

from slam.errors import ConfigError, EvaluationError  # noqa: E402
from slam.vpr_run import VprOptions, run_vpr  # noqa: E402


def _opts(tmp_path, **kw):
    shared_path("nordland", "summer")
    base = dict(reference="nordland-summer", query="nordland-winter", data_root=str(SHARED_DATA),
                cache_dir=str(tmp_path / "cache"), frames=150, output=str(tmp_path / "out"))
    return VprOptions(**{**base, **kw})


def test_vpr_seqslam_writes_metrics_matches_and_plots(tmp_path):
    res = run_vpr(_opts(tmp_path, method="seqslam", ds=10))
    out = Path(res.output)
    m = json.loads((out / "metrics.json").read_text())
    for key in ("auc", "recall_at_1", "precision_at_100_recall", "tolerance_frames", "match_seconds",
                "train_seconds", "method", "ds", "descriptor", "positions", "average_precision",
                "recall_at_5", "recall_at_10", "frames"):
        assert key in m
    assert m["method"] == "seqslam" and m["ds"] == 10 and m["tolerance_frames"] == 20 and m["frames"] == 150
    assert m["positions"] == "none" and m["descriptor"] == "patchnorm"
    assert 0.0 <= m["auc"] <= m["recall_at_1"] <= m["recall_at_5"] <= m["recall_at_10"] <= 1.0
    assert m["recall_at_1"] > 0.5  # summer -> winter with 10-frame sequences on this stretch
    rows = list(csv.DictReader((out / "matches.csv").open()))
    assert list(rows[0]) == ["query", "rank", "reference", "score", "confidence", "correct"]
    assert len(rows) == 150 * 5 and m["top_k"] == 5  # the default: 5 matches per query
    rows = [r for r in rows if r["rank"] == "1"]
    assert len(rows) == 150
    # Frame-aligned ground truth: correct <=> |reference - query| <= ds + 10.
    for r in rows:
        assert int(r["correct"]) == int(abs(int(r["reference"]) - int(r["query"])) <= 20)
    assert (out / "pr_curve.png").stat().st_size > 1000 and (out / "score_matrix.png").stat().st_size > 1000
    # The cache now holds both traversals: a second run reads them.
    assert len(list((tmp_path / "cache").rglob("descriptors.npy"))) == 2


def test_vpr_single_and_delta_and_tolerance(tmp_path):
    single = run_vpr(_opts(tmp_path, method="single", ds=5, output=str(tmp_path / "s"), plots=False))
    assert single.metrics["ds"] == 1 and single.metrics["tolerance_frames"] == 11
    delta = run_vpr(_opts(tmp_path, method="delta", ds=4, tolerance=0, output=str(tmp_path / "d"), plots=False))
    assert delta.metrics["tolerance_frames"] == 0
    np.testing.assert_array_equal(delta.correct[:, 0], delta.idx[:, 0] == np.arange(150))


def test_vpr_bad_method_and_max_distance_without_positions(tmp_path, rng):
    with pytest.raises(ConfigError, match="unknown method"):
        run_vpr(_opts(tmp_path, method="netvlad"))
    import cv2

    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(6):
        cv2.imwrite(str(folder / f"{i:03d}.png"), rng.integers(0, 255, (32, 64), dtype=np.uint8))
    # No truth is a normal case (tests/test_vpr_ground_truth.py); a metre tolerance needs positions.
    with pytest.raises(EvaluationError, match="--max-distance needs positions"):
        run_vpr(VprOptions(reference=f"folder:{folder}", query=f"folder:{folder}", method="single",
                           cache_dir="", output=str(tmp_path / "o"), max_distance_m=5.0))


def test_vpr_deepseqslam_patchnorm_trains_on_augmented_copies_and_uses_gps(tmp_path):
    pytest.importorskip("torch")
    kw = dict(method="deepseqslam", ds=2, positions="gps:20", frames=120, plots=False, params={"hidden": 128})
    res = run_vpr(_opts(tmp_path, output=str(tmp_path / "a"), **kw))
    assert res.metrics["augmented_copies"] == 8  # patchnorm default: augmented reference copies
    assert res.metrics["positions"] == "gps:20" and res.metrics["recall_at_1"] > 0.9  # GPS names the place
    # the whole recipe that ran is recorded (issue 13): descriptor and size, network, whitening, epochs
    r = res.metrics["recipe"]
    assert r["descriptor"] == "patchnorm" and r["descriptor_dim"] == 64 * 32 and r["augmented_copies"] == 8
    st = r["recognizer"]["settings"]
    assert r["recognizer"]["class"] == "DeepSeqSLAM" and st["hidden"] == 128 and st["ds"] == 2
    assert isinstance(st["whiten"], int) and st["epochs"] is not None and st["imprint"] is not None
    json.dumps(res.metrics)  # JSON-safe
    off = run_vpr(_opts(tmp_path, output=str(tmp_path / "b"), **{**kw, "params": {"hidden": 128, "augment": 0}}))
    assert off.metrics["augmented_copies"] == 0
    with pytest.raises(ConfigError, match="augment"):
        run_vpr(_opts(tmp_path, output=str(tmp_path / "c"), **{**kw, "augment": -1}))


def test_slam_vpr_cli_accepts_the_openseqslam_descriptor(tmp_path):
    import cv2

    from loop_closure.descriptors.openseqslam import openseqslam_patchnorm
    from slam.cli import main

    summer = shared_path("nordland", "summer")
    args = ["vpr", "-r", "nordland-summer", "-q", "nordland-winter", "-m", "single", "-d", "openseqslam",
            "--data-root", str(SHARED_DATA), "--cache-dir", str(tmp_path / "cache"), "--frames", "40",
            "-o", str(tmp_path / "out"), "--no-plots", "--quiet"]
    assert main(args) == 0
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["descriptor"] == "openseqslam" and m["frames"] == 40
    # The cached reference descriptors are the reproduction preprocessing of the frames.
    rgb = np.stack([cv2.imread(str(f))[..., ::-1] for f in sorted(summer.glob("images-*.png"))[:40]])
    cached = {p.parent.name: np.load(p) for p in (tmp_path / "cache").rglob("descriptors.npy")}
    assert len(cached) == 2 and all(name.startswith("openseqslam-") for name in cached)
    assert any(np.array_equal(x, openseqslam_patchnorm(rgb)) for x in cached.values())


def test_vpr_odometry_map_runs_any_method_through_the_route_filter(tmp_path):
    """--positions odometry:map: single-frame scores + the query's simulated odometry along the
    reference route; the filter's matches beat the frames alone and metrics.json says how."""
    kw = dict(method="single", ds=1, frames=300, plots=False)
    raw = run_vpr(_opts(tmp_path, output=str(tmp_path / "raw"), **kw))
    res = run_vpr(_opts(tmp_path, output=str(tmp_path / "map"), positions="odometry:map", **kw))
    m = json.loads((Path(res.output) / "metrics.json").read_text())
    assert m["positions"] == "odometry:map" and m["route_filter"]["kidnap"] == 0.001
    assert m["route_filter"]["route_length_m"] > 10_000  # 300 Nordland frames, ~240 m apart
    assert m["recall_at_1"] >= raw.metrics["recall_at_1"] + 0.2
    assert m["auc"] > raw.metrics["auc"] + 0.2


def test_vpr_max_distance_records_metres_and_recalls_over_the_queries_with_a_place(tmp_path):
    res = run_vpr(_opts(tmp_path, method="single", ds=1, frames=150, plots=False, max_distance_m=100.0))
    m = res.metrics
    assert m["tolerance_frames"] is None and m["tolerance_m"] == 100.0  # metres decided, not frames
    # One per-frame track for both seasons: every winter frame has its summer frame within 100 m
    n_true = m["queries_with_truth"]
    assert n_true == 150
    assert m["recall_at_1"] == pytest.approx(m["correct"] / n_true)


def test_a_rerun_into_the_same_output_leaves_no_file_of_the_earlier_run(tmp_path):
    """A run with truth wrote pr_curve.png; the same folder rerun without truth kept it beside
    "ground_truth": "none". The earlier run's outputs go; other files in the folder stay."""
    import cv2

    folder = tmp_path / "imgs"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(8):
        cv2.imwrite(str(folder / f"{i:03d}.png"), rng.integers(0, 255, (32, 64), dtype=np.uint8))
    out = tmp_path / "out"
    kw = dict(reference=f"folder:{folder}", query=f"folder:{folder}", method="single", cache_dir="", output=str(out))
    truth = tmp_path / "gt.csv"
    truth.write_text("".join(f"{i},{i}\n" for i in range(8)))
    run_vpr(VprOptions(ground_truth=str(truth), **kw))
    assert (out / "pr_curve.png").exists()
    (out / "notes.txt").write_text("mine")
    run_vpr(VprOptions(**kw))
    assert json.loads((out / "metrics.json").read_text())["ground_truth"] == "none"
    assert not (out / "pr_curve.png").exists() and (out / "notes.txt").read_text() == "mine"


def test_vpr_negative_tolerances_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="--tolerance"):
        run_vpr(_opts(tmp_path, method="single", ds=1, frames=20, plots=False, tolerance=-1))
    with pytest.raises(ConfigError, match="--max-distance"):
        run_vpr(_opts(tmp_path, method="single", ds=1, frames=20, plots=False, max_distance_m=-5.0))
