"""Monocular mapping and relocalization on the rendered town, real components (OpenCV VO, KLT,
SIFT, GPS fixes of the dataset): the chain in metres by the GPS, the map's own structure for
verification, and a monocular session that never reads a depth image."""

from __future__ import annotations

import numpy as np
import pytest

from slam.datasets.registry import open_sequence


@pytest.fixture(scope="module")
def day():
    return open_sequence("synthetic-day", width=256, height=192, frames=130, lidar=False)


def test_gps_puts_a_drifting_mono_chain_in_metres(day):
    from slam.pipeline.adapters import gps_by_frame
    from slam.pipeline.metric_scale import scaled_step, window_scales
    from slam.pipeline.odometry import run_chain

    chain = run_chain(day, "mono", {})
    fixes = gps_by_frame(day)
    ks = np.array(sorted(fixes))
    fit = window_scales(chain.poses(), ks, np.stack([fixes[k].position for k in ks]), 6.0)
    true = np.linalg.norm(np.diff(day.path.poses[:, :3, 3], axis=0), axis=1)
    raw = np.linalg.norm(chain.rel[1:, :3, 3], axis=1)
    metric = np.array([np.linalg.norm(scaled_step(chain.rel[k], chain.information[k], fit.scale[k], 0.1)[0][:3, 3])
                       for k in range(1, len(chain.rel))])
    ok = chain.ok[1:]
    # the raw chain shrinks several-fold over these frames; in metres the route has its length
    assert raw[ok][-20:].sum() / true[ok][-20:].sum() < 0.5
    assert abs(metric.sum() / true.sum() - 1.0) < 0.1
    assert abs(np.median(metric[ok] / true[ok]) - 1.0) < 0.1


def test_map_structure_gives_a_metric_verification_without_any_depth_image(day):
    """The reference frame's depth comes from its map neighbours (their poses, KLT), never from the
    rendered depth; the query's depth is not read either (a monocular sensor)."""
    from slam.pipeline.verify import MAP_DEPTH, MapStructure, Verifier

    poses = np.stack(day.path.poses)
    ms = MapStructure(lambda r: day[int(r)], poses, day.rig, {"features": "sift"}, 2.0)
    r = 60
    f = ms.frame(r)
    assert "depth" not in f.images and "right" not in f.images
    d, true = f.images[MAP_DEPTH], day[r].images["depth"]
    m = d > 0
    assert m.sum() >= 50
    m &= true > 0  # (the sky has no rendered depth)
    assert abs(np.median(d[m] / true[m]) - 1.0) < 0.05  # the map's scale, triangulated
    v = Verifier(day.rig, {"features": "sift", "min_inliers": 13}, depth=False)
    q = day[r + 1]  # one frame on: the same place seen again
    res = v.verify(q, f)
    assert res is not None and res.T_query_ref is not None
    T_true = np.linalg.inv(day.path.poses[r + 1]) @ day.path.poses[r]
    assert np.linalg.norm(res.T_query_ref[:3, 3] - T_true[:3, 3]) < 0.3
    # without the map's structure and without depth: the essential matrix, a rotation only
    bare = v.verify(q, day[r])
    assert bare is not None and bare.T_query_ref is None and bare.R_query_ref is not None
    from slam.geometry import rotation_angle

    assert np.degrees(rotation_angle(bare.R_query_ref.T @ T_true[:3, :3])) < 2.0
