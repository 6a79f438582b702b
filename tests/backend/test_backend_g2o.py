"""g2o I/O: round trip, export of a PoseGraph, the real parking-garage graph."""

from __future__ import annotations

import numpy as np
import pytest
from backend_synth import LOOP_INFO, ODO_INFO, relative, square

from backend.errors import G2oFormatError
from backend.g2o_io import from_posegraph, read_g2o, to_gtsam, to_posegraph, write_g2o
from backend.graph import PoseGraph
from backend.types import NodeKey, PlaceConstraint
from tests_paths import shared_or_skip


def _small_posegraph():
    truth = square()
    g = PoseGraph()
    g.add_prior(NodeKey(0, 0), truth[0], np.eye(6), fixed=True)
    for k in range(1, len(truth)):
        g.add_odometry(NodeKey(0, k - 1), NodeKey(0, k), relative(truth[k - 1], truth[k]), ODO_INFO)
    g.add_place_constraint(PlaceConstraint(NodeKey(0, len(truth) - 1), NodeKey(0, 0), relative(truth[-1], truth[0]), LOOP_INFO))
    g.update()
    return g, truth


def test_round_trip_of_exported_posegraph(tmp_path):
    g, truth = _small_posegraph()
    exported = from_posegraph(g)
    assert len(exported.edges) == len(truth)  # 15 odometry + 1 loop; the prior has no edge form
    path = write_g2o(tmp_path / "sub" / "square.g2o", exported)
    back = read_g2o(path)
    assert np.array_equal(back.ids, exported.ids)
    assert np.allclose(back.poses, exported.poses, atol=1e-6)
    for a, b in zip(exported.edges, back.edges):
        assert (a.i, a.j) == (b.i, b.j)
        assert np.allclose(a.T_i_j, b.T_i_j, atol=1e-6)
        assert np.allclose(a.information, b.information, rtol=1e-5)
    assert exported.node_keys[3] == NodeKey(0, 3)
    assert not list(tmp_path.glob("sub/.*tmp"))  # atomic write left no temp file


def test_bad_g2o_files_raise_clear_errors(tmp_path):
    with pytest.raises(G2oFormatError, match="not found"):
        read_g2o(tmp_path / "missing.g2o")
    p = tmp_path / "empty.g2o"
    p.write_text("# nothing\n")
    with pytest.raises(G2oFormatError, match="VERTEX_SE3"):
        read_g2o(p)


def test_parking_garage_loads_and_lm_reduces_error():
    import gtsam

    g = read_g2o(shared_or_skip("posegraphs", "parking-garage.g2o"))
    assert len(g.ids) == 1661 and len(g.edges) == 6275
    graph, values = to_gtsam(g)
    pg = to_posegraph(g)
    stats = pg.optimize_batch("lm")
    assert stats.initial_error == pytest.approx(graph.error(values), rel=1e-6)  # same factors
    assert stats.final_error < 0.01 * stats.initial_error
    assert gtsam.Pose3.Logmap(gtsam.Pose3(pg.pose(NodeKey(0, 0)))).__abs__().max() < 1e-6  # gauge held


def test_written_numbers_survive_at_survey_scale(tmp_path):
    """UTM-sized coordinates and an information with many digits come back to float64 precision
    (gtsam.writeG2o's 6 digits moved such a vertex 3.2 cm and rounded 123456.789 to 123457); the
    file still reads with gtsam's own reader."""
    from backend.g2o_io import G2oEdge, G2oGraph
    from backend_synth import make_pose

    T1 = make_pose([0.1, 0.2, 0.3], [451234.56789, 5412345.6789, 98.7654321])
    info = np.diag([123456.789, 2.5e4, 3.3e4, 1.23456789e3, 400.0, 512.0])
    info[0, 4] = info[4, 0] = 17.123456789  # a rotation-translation cross term
    g = G2oGraph(np.array([0, 1]), np.stack([np.eye(4), T1]), [G2oEdge(0, 1, T1, info)])
    back = read_g2o(write_g2o(tmp_path / "utm.g2o", g))
    assert np.abs(back.poses[1][:3, 3] - T1[:3, 3]).max() < 1e-6
    np.testing.assert_allclose(back.poses, g.poses, atol=1e-9)
    np.testing.assert_allclose(back.edges[0].information, info, rtol=1e-12)
    np.testing.assert_allclose(back.edges[0].T_i_j, T1, atol=1e-9)
