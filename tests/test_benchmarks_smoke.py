"""The benchmark scripts run and print their JSON contracts (small sizes; the full runs are in the
README)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import REPO, SHARED_DATA, shared_path


def _json_lines(args: list[str], timeout: int = 300) -> list[dict]:
    p = subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stderr[-2000:]
    return [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]


def test_nordland_benchmark_odometry_map_rows(tmp_path):
    shared_path("nordland", "summer")
    rows = _json_lines(["benchmarks/nordland.py", "--json", "--frames", "300", "--methods", "single,delta",
                        "--ds", "2", "--positions", "odometry:map", "--descriptors", "patchnorm",
                        "--data", str(SHARED_DATA), "--cache", str(tmp_path / "cache")])
    by = {(r["method"], r["positions"]): r for r in rows}
    assert set(by) == {("single", "none"), ("single", "odometry:map"), ("delta", "none"), ("delta", "odometry:map")}
    for m in ("single", "delta"):
        filtered, raw = by[(m, "odometry:map")], by[(m, "none")]
        for key in ("auc", "average_precision", "recall_at_1", "tolerance_frames", "match_seconds", "frames"):
            assert key in filtered
        assert filtered["odometry_noise_factor"] == 1.0 and filtered["route_filter_seconds"] > 0
        assert filtered["auc"] > raw["auc"] + 0.2  # the odometry along the route carries the matches


def test_matching_scale_prints_one_record_per_method():
    pytest.importorskip("torch")
    rows = _json_lines(["benchmarks/matching_scale.py", "--json", "--frames", "1500", "--methods", "single,deepseqslam",
                        "--ds", "4"])
    assert [r["method"] for r in rows] == ["single", "deepseqslam"]
    for r in rows:
        assert r["frames"] == 1500 and r["seconds"] > 0 and r["peak_rss_mb"] > 0
    deep = rows[1]
    assert deep["top1_hit_rate"] > 0.9 and deep["gflop"] > deep["gflop_head"] > 0
