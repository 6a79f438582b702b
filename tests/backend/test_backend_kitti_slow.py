"""The KITTI 00 false-loop benchmark as a (slow) test: robust fusion survives 30 % false loops."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from tests_paths import shared_or_skip

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_kitti00_robust_fusion_with_30_percent_false_loops():
    gt = shared_or_skip("trajectories", "KITTI_00_gt.txt")
    spec = importlib.util.spec_from_file_location("bench_backend", REPO / "benchmarks" / "backend.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = bench.bench_kitti(gt, stride=4, seed=1, extras=False)
    assert out["ate_robust_0_m"] < 0.5 * out["ate_odometry_m"]
    assert out["ate_robust_30_m"] < 1.5 * out["ate_robust_0_m"]
    assert out["ate_nonrobust_30_m"] > 5 * out["ate_robust_30_m"]
