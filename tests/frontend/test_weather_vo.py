"""Stereo VO under weather: particles (snow flakes, rain streaks, lens droplets) over a static
scene must not take the motion estimate with them, at the small render size the session uses."""

import numpy as np
import pytest

from frontend.features import FeatureParams, corner_spacing
from frontend.geometry_utils import inverse_pose
from frontend.stereo import StereoOdometry


def test_corner_spacing_follows_the_image():
    p = FeatureParams()
    assert corner_spacing(p, (192, 256)) == 5
    assert corner_spacing(p, (384, 512)) == 10
    assert corner_spacing(p, (370, 1226)) == 10  # capped
    assert corner_spacing(FeatureParams(min_distance=7), (192, 256)) == 7


@pytest.mark.parametrize("condition", ["snow", "rain"])
def test_stereo_vo_rides_through_weather(condition):
    from slam.datasets.registry import open_sequence

    n = 30
    ds = open_sequence(f"synthetic-{condition}", width=256, height=192, frames=n, lidar=False)
    vo = StereoOdometry(ds.rig)
    ok, err, length = [], [], []
    prev = None
    for i in range(n):
        f = ds[i]
        s = vo.step(f.timestamp, f.images)
        if prev is not None:
            T_gt = inverse_pose(prev) @ f.gt_pose
            ok.append(s.ok)
            length.append(np.linalg.norm(T_gt[:3, 3]))
            if s.ok:
                err.append(np.linalg.norm(T_gt[:3, 3] - s.T_prev_curr[:3, 3]))
        prev = f.gt_pose
    # before: 1 of 60 (snow) and 2 of 60 (rain) steps tracked at this size
    assert np.mean(ok) >= 0.9, f"{condition}: tracked {sum(ok)} of {len(ok)} steps"
    # the particles do not drag the estimate: steps are right to a fraction of their length
    assert np.median(err) < 0.25 * np.median(length), (np.median(err), np.median(length))


def test_rgbd_vo_measures_from_depth_where_snow_breaks_the_corners():
    """Snow flakes are corners whose depth is the scene behind them: the sparse PnP fails on a
    third of the steps at the session's size. The dense RGB-D fallback (frontend.rgbd) measures
    those steps from the depth images, held to the constant-velocity model's own spread."""
    from frontend.rgbd import RgbdOdometry
    from slam.datasets.registry import open_sequence

    n = 60
    ds = open_sequence("synthetic-snow", width=256, height=192, frames=n, lidar=False)
    frames = [ds[i] for i in range(n)]
    result = {}
    for fallback in (False, True):
        vo = RgbdOdometry(ds.rig, dense_fallback=fallback)
        ok, dense_err = [], []
        for prev, f in zip([None] + frames[:-1], frames):
            s = vo.step(f.timestamp, f.images)
            if prev is None:
                continue
            ok.append(s.ok)
            if s.message.startswith("dense RGB-D"):
                T_gt = inverse_pose(prev.gt_pose) @ f.gt_pose
                dense_err.append(np.linalg.norm(T_gt[:3, 3] - s.T_prev_curr[:3, 3]))
        result[fallback] = (np.mean(ok), dense_err)
    sparse_share, none = result[False]
    share, dense_err = result[True]
    assert not none
    # measured: 41 of 59 steps without the fallback, 58 of 59 with it (17 dense steps, <= 0.28 m
    # off on ~2.8 m steps)
    assert sparse_share < 0.8 and share >= 0.95, (sparse_share, share)
    assert len(dense_err) >= 10 and max(dense_err) < 0.5, dense_err


def test_rgbd_dense_fallback_does_not_run_away_where_the_scene_has_no_structure():
    """The day's frames 379-400: a ground plane and sky, the sparse PnP lost on every step. Before
    the motion-model gate, one dense step 5 m off became the next guess and the steps grew to 40 m
    (the map's path doubled). Now a rescue is held to the velocity changes seen on this sequence:
    the stretch stays constant-velocity guesses, and the path stays the true one's length."""
    from frontend.rgbd import RgbdOdometry
    from slam.datasets.registry import open_sequence

    ds = open_sequence("synthetic-day", width=256, height=192, lidar=False)
    vo = RgbdOdometry(ds.rig)
    prev, est, true, dense_err = None, 0.0, 0.0, []
    for i in range(360, 402):
        f = ds[i]
        s = vo.step(f.timestamp, f.images)
        if prev is not None:
            T_gt = inverse_pose(prev) @ f.gt_pose
            est += np.linalg.norm(s.T_prev_curr[:3, 3])
            true += np.linalg.norm(T_gt[:3, 3])
            if s.message.startswith("dense RGB-D"):
                dense_err.append(np.linalg.norm(T_gt[:3, 3] - s.T_prev_curr[:3, 3]))
        prev = f.gt_pose
    # measured: 2 dense steps (0.08, 0.26 m off), path 87 m against 94 m
    assert dense_err and max(dense_err) < 0.5, dense_err
    assert 0.8 < est / true < 1.2, (est, true)
