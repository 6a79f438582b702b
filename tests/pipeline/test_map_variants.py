"""Maps of one reference built with different odometry sources live side by side and are reused."""

import numpy as np
import pytest

from slam.pipeline import build_map, default_map_dir, load_session_config
from slam.pipeline.presets import preset_for


@pytest.mark.timeout(300)
def test_two_sources_maps_coexist_and_are_reused(tmp_path):
    name, preset = preset_for("synthetic-day")

    def cfg_for(source):
        return load_session_config(None, {
            "output": {"root": str(tmp_path)}, "odometry": {"source": source},
            "session": {"dataset_options": {"frames": 24, "width": 128, "height": 96}}}, preset, name)

    stereo, gps = cfg_for("stereo"), cfg_for("gps")
    d_stereo, d_gps = default_map_dir(stereo, "synthetic-day"), default_map_dir(gps, "synthetic-day")
    assert d_stereo != d_gps and d_stereo.parent == d_gps.parent == tmp_path / "maps" / "synthetic-day"
    other_town = load_session_config(None, {"output": {"root": str(tmp_path)}, "session": {"dataset_options": {
        "frames": 24, "width": 128, "height": 96, "seed": 1}}}, preset, name)
    assert default_map_dir(other_town, "synthetic-day") not in (d_stereo, d_gps)  # another town, another map
    first = build_map("synthetic-day", stereo, d_stereo)
    assert first.stages_run  # built
    build_map("synthetic-day", gps, d_gps)
    # switching back and forth rebuilds nothing and keeps both maps
    assert build_map("synthetic-day", stereo, d_stereo).stages_run == []
    assert build_map("synthetic-day", gps, d_gps).stages_run == []
    assert (d_stereo / "odometry.npz").exists() and (d_gps / "odometry.npz").exists()
    # a GPS query in the stereo survey map (session.mapping.odometry): the stereo map, reused as is
    survey = load_session_config(None, {
        "output": {"root": str(tmp_path)}, "odometry": {"source": "gps"},
        "session": {"mapping": {"odometry": "stereo"}, "dataset_options": {"frames": 24, "width": 128, "height": 96}}},
        preset, name)
    assert default_map_dir(survey, "synthetic-day") == d_stereo
    assert build_map("synthetic-day", survey).stages_run == []
    assert survey.slam.odometry.source == "gps"  # the query's own source is untouched

    # every map pose's marginal covariance is kept (graph stage): the GPS map knows it is less sure
    from slam.pipeline.mapfile import load_session_map
    from slam.pipeline.mapfile import COVARIANCES

    sig = {}
    for d in (d_stereo, d_gps):
        c = load_session_map(d, stereo).pose_covariances
        assert c.shape == (24, 6, 6) and np.all(np.linalg.eigvalsh(c) > 0)
        sig[d] = float(np.median(np.sqrt(np.trace(c[:, 3:, 3:], axis1=1, axis2=2))))
    assert sig[d_gps] > sig[d_stereo]
    # a map saved before the covariances re-solves its graph once, to the same poses, and only that
    poses = np.load(d_stereo / "graph_poses.npy")
    (d_stereo / COVARIANCES).unlink()
    assert build_map("synthetic-day", stereo, d_stereo).stages_run == ["graph"]
    np.testing.assert_array_equal(np.load(d_stereo / "graph_poses.npy"), poses)
    assert (d_stereo / COVARIANCES).exists()
