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
