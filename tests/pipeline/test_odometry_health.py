"""Odometry health: the failed-step share, gaps, a frozen source, and the session's warning."""

import logging

import numpy as np

from slam.pipeline.odometry_health import WARN_FAILED_SHARE, odometry_health


def _steps(n, dx=1.0):
    rel = np.repeat(np.eye(4)[None], n, axis=0)
    rel[1:, 0, 3] = dx
    return rel


def test_share_and_longest_gap():
    ok = np.ones(11, bool)
    ok[[3, 4, 5, 9]] = False
    h = odometry_health(ok, _steps(11), "stereo")
    assert (h.steps, h.failed_steps, h.longest_failed_run) == (10, 4, 3)
    assert h.failed_share == 0.4 and h.failed_share > WARN_FAILED_SHARE
    assert h.warning is not None and "4 of 10" in h.warning and not h.frozen
    assert abs(h.path_length_m - 10.0) < 1e-9


def test_healthy_chain_has_no_warning():
    ok = np.ones(101, bool)
    ok[50] = False
    h = odometry_health(ok, _steps(101))
    assert h.warning is None and h.failed_share == 0.01
    assert h.to_metrics()["odometry_failed_share"] == 0.01


def test_frozen_source_says_so_even_when_it_claims_success():
    h = odometry_health(np.ones(20, bool), _steps(20, dx=0.0), "stereo")
    assert h.frozen and h.failed_steps == 0
    assert "never moved" in h.warning


def test_session_reports_and_warns(tmp_path, caplog):
    from slam.pipeline.odometry import OdometryChain
    from slam.pipeline.session_info import odometry_health_metrics as _odometry_health
    from slam.pipeline.trace import LoopTrace

    n = 12
    local = np.repeat(np.eye(4)[None], n, axis=0)  # frozen query odometry
    ok = np.zeros(n, bool)
    ok[0] = True
    trace = LoopTrace(np.arange(n, dtype=float), local, np.zeros(n, bool), local, [], np.full(n, np.inf), [], 0.0, ok,
                      local, np.zeros((n, 4), np.float32), None)
    OdometryChain(np.arange(n, dtype=float), _steps(n), np.zeros((n, 6, 6)), np.ones(n, bool)).save(tmp_path / "odometry.npz")
    with caplog.at_level(logging.WARNING):
        m = _odometry_health(trace, tmp_path, "stereo", "q")
    assert m["odometry_failed_share"] == 1.0 and m["odometry_frozen"]
    assert m["map_odometry_failed_share"] == 0.0 and not m["map_odometry_frozen"]
    assert any("never moved" in r.getMessage() for r in caplog.records)
