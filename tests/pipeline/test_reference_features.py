"""Reference features kept in the map folder (``slam.pipeline.verify.ReferenceFeatures``): a later
session verifies against them without reading (rendering) the reference frame, and gets the very
pose the images give; a file that does not read is rebuilt, never trusted. Real OpenCV SIFT on the
rendered town."""

from __future__ import annotations

import numpy as np
import pytest

from slam.datasets.registry import open_sequence


@pytest.fixture(scope="module")
def day():
    return open_sequence("synthetic-day", width=256, height=192, frames=40, lidar=False)


def test_kept_features_verify_like_the_images_and_skip_the_read(day, tmp_path, caplog):
    from loop_closure.verification import extract_features
    from slam.pipeline.verify import FEATURES_KEY, ReferenceFeatures, Verifier

    v = Verifier(day.rig, {"features": "sift", "min_inliers": 13})
    reads: list[int] = []

    def read(r):
        reads.append(int(r))
        return day.read(int(r), ("left", "depth"))

    q, r = day[21], 20  # one frame on: the same place seen again
    direct = v.verify(q, day[r])  # the images, as before features were kept
    assert direct is not None and direct.T_query_ref is not None
    D = np.arange(12.0).reshape(3, 4)  # stands for the map's place descriptors
    path = ReferenceFeatures.file_for(tmp_path, v, "sensor depth", D)
    first = ReferenceFeatures(read, v, path, day.timestamps)
    got = v.verify(q, first.frame(r))
    np.testing.assert_allclose(got.T_query_ref, direct.T_query_ref, atol=1e-9)
    assert reads == [r] and got.inliers == direct.inliers
    first.save()
    assert path.exists()
    # SIFT's float descriptors are whole numbers: kept as uint8, exactly
    f = extract_features(day[r].images["left"], "sift")
    assert f.desc.dtype == np.uint8 and len(f) > 50

    later = ReferenceFeatures(read, v, path, day.timestamps)
    frame = later.frame(r)
    assert set(frame.images) == {FEATURES_KEY} and reads == [r] and later.hits == 1  # no read
    again = v.verify(q, frame)
    np.testing.assert_allclose(again.T_query_ref, direct.T_query_ref, atol=1e-9)
    assert again.inliers == direct.inliers
    # another depth source, or a map of other images (descriptors) is another file
    assert ReferenceFeatures.file_for(tmp_path, v, "map structure", D, np.eye(4)[None]) != path
    assert ReferenceFeatures.file_for(tmp_path, v, "sensor depth", D + 1) != path
    assert ReferenceFeatures.file_for(tmp_path, v, "sensor depth", D.copy()) == path

    path.write_bytes(b"not an npz")
    with caplog.at_level("WARNING"):
        rebuilt = ReferenceFeatures(read, v, path, day.timestamps)
    assert "unreadable" in caplog.text
    rebuilt.frame(r)
    assert reads == [r, r]  # extracted again, not trusted


def test_a_query_frame_verified_twice_is_detected_once(day, monkeypatch):
    """A query frame verified against two places (its match, then the map place nearest the
    estimate) extracts its features once, and each verification is the one a fresh verifier gives."""
    import loop_closure.verification as lv
    from slam.pipeline.verify import Verifier

    calls = []
    real = lv.extract_features
    monkeypatch.setattr(lv, "extract_features", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    v = Verifier(day.rig, {"features": "sift", "min_inliers": 13})
    q = day[21]
    a, b = v.verify(q, day[20]), v.verify(q, day[22])
    assert len(calls) == 3  # the query once, each reference once
    for got, r in ((a, 20), (b, 22)):
        fresh = Verifier(day.rig, {"features": "sift", "min_inliers": 13}).verify(q, day[r])
        assert got is not None and got.inliers == fresh.inliers
        np.testing.assert_array_equal(got.T_query_ref, fresh.T_query_ref)
    calls.clear()
    v.verify(day[23], day[22])
    assert len(calls) == 2  # another query frame: detected again


def test_a_monocular_query_in_a_map_surveyed_with_depth_gets_a_metric_pose(day):
    """session.mapping.odometry: the map's sensor (depth) is not the query's (one camera). The
    query's own depth image is never read; the reference's is, and PnP gives the metric pose that
    a session with depth on both sides gets (the query's depth plays no part in it)."""
    from slam.pipeline.verify import Verifier

    params = {"features": "sift", "min_inliers": 13}
    q, ref = day[21], day[20]
    both = Verifier(day.rig, params).verify(q, ref)
    mono_in_survey = Verifier(day.rig, params, depth=False, reference_depth=True)
    got = mono_in_survey.verify(q, ref)
    assert got is not None and got.T_query_ref is not None  # metric
    np.testing.assert_allclose(got.T_query_ref, both.T_query_ref, atol=1e-9)
    assert mono_in_survey._depth(q) is None and mono_in_survey._depth(ref, reference=True) is not None
    # a monocular map (no depth on either side): the essential matrix, a rotation and no pose
    mono = Verifier(day.rig, params, depth=False).verify(q, ref)
    assert mono is None or (mono.T_query_ref is None and mono.R_query_ref is not None)
