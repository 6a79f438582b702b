"""pycolmap offline SfM on the KITTI snippet (slow: minutes of CPU SIFT + mapping on 2 cores)."""

from __future__ import annotations

import numpy as np
import pytest

from frontend.registry import create_source
from frontend_data import KITTI, ate, chain, kitti_frames, kitti_rig, need


def test_colmap_steps_from_poses_mark_gaps():
    src = create_source("colmap", None)
    P = {k: np.eye(4) for k in (0, 1, 3)}
    for k in P:
        P[k][0, 3] = k
    steps = src._steps(P, 4)
    assert [s.ok for s in steps] == [True, True, False, False]
    assert np.isclose(chain(steps)[2][0, 3], 2.0)  # interpolated guess
    assert np.isclose(chain(steps)[3][0, 3], 3.0)


@pytest.mark.slow
def test_colmap_registers_kitti_snippet():
    need(KITTI)
    frames, gt = kitti_frames(KITTI)
    src = create_source("colmap", kitti_rig())
    assert src.offline
    steps = src.run_offline([{"left": im["left"]} for _, im in frames], [t for t, _ in frames])
    assert len(steps) == len(frames)
    assert src.registered.mean() >= 0.9
    assert ate(chain(steps), gt, sim3=True) < 0.5


def test_colmap_info_logs_only_when_verbose(capfd, caplog):
    """pycolmap's glog INFO flood (per image, per BA step) stays off stderr unless INFO is wanted,
    and the process-wide glog level is restored afterwards."""
    import logging

    import pycolmap

    rng = np.random.default_rng(0)
    frames = [{"left": rng.integers(0, 255, (96, 128), dtype=np.uint8)} for _ in range(3)]
    before = pycolmap.logging.minloglevel
    steps = create_source("colmap", None).run_offline(frames, [0.0, 0.1, 0.2])
    assert [s.ok for s in steps] == [False, False, False]  # noise images: nothing registers, reported
    err = capfd.readouterr().err
    assert "Feature extraction" not in err and pycolmap.logging.minloglevel == before
    with caplog.at_level(logging.INFO, logger="frontend.colmap"):
        create_source("colmap", None).run_offline(frames, [0.0, 0.1, 0.2])
    assert "Feature extraction" in capfd.readouterr().err


def test_missing_pycolmap_is_a_clear_error_before_any_frame(monkeypatch):
    """pycolmap is the optional extra `sfm`: without it the source says so when it is created, and
    `slam odometry` turns that into one ConfigError line instead of a traceback after the run."""
    import importlib.util

    from slam.errors import ConfigError
    from slam.odometry_run import run_odometry

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pycolmap" else real(name, *a))
    with pytest.raises(ImportError, match=r"deepseqslam\[sfm\]"):
        create_source("colmap", None)

    class NeverRead:  # the error must come before any frame is loaded
        name, condition, rig, gt = "x", "", None, None

        def __len__(self):
            return 3

        def __getitem__(self, i):
            raise AssertionError("a frame was read")

    with pytest.raises(ConfigError, match=r"odometry source 'colmap': .*pip install"):
        run_odometry(NeverRead(), "colmap", {}, None)
