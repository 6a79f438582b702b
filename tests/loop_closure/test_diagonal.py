"""The velocity-1 diagonal sequence match: hand-made cases, causal edges, query vs batch, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from loop_closure.base import PlaceRecognizer, QueryWindow
from loop_closure.diagonal import DiagonalMatch, diagonal_means
from loop_closure.route_filter import score_blocks
from loop_closure.single import SingleFrame


def _brute_force(s: np.ndarray, ds: int) -> np.ndarray:
    """The definition, cell by cell: mean of s[k - t, j - t] over t < ds with both indices >= 0."""
    m, n = s.shape
    out = np.empty((m, n))
    for k in range(m):
        for j in range(n):
            terms = [s[k - t, j - t] for t in range(ds) if k - t >= 0 and j - t >= 0]
            out[k, j] = np.mean(terms)
    return out


def _aliased_similarity() -> np.ndarray:
    """6 query frames revisiting 6 places in order; query frame 3 looks more like place 5."""
    s = np.full((6, 6), 0.2)
    np.fill_diagonal(s, 0.9)
    s[3, 3], s[3, 5] = 0.5, 0.95
    return s


def test_hand_made_similarity_single_frame_is_wrong_the_diagonal_recovers_the_place():
    s = _aliased_similarity()
    assert np.argmax(s, axis=1).tolist() == [0, 1, 2, 5, 4, 5]  # single frame: frame 3 -> place 5
    scores = diagonal_means(s, ds=3)
    assert np.argmax(scores, axis=1).tolist() == [0, 1, 2, 3, 4, 5]
    assert scores[3, 3] == pytest.approx((0.9 + 0.9 + 0.5) / 3, abs=1e-6)
    assert scores[3, 5] == pytest.approx((0.95 + 0.2 + 0.2) / 3, abs=1e-6)
    np.testing.assert_allclose(scores, _brute_force(s, 3), atol=1e-6)


def test_hand_made_descriptors_through_the_recognizer():
    # Reference places are the unit axes, so cos(query, place j) = query[j] / |query|: rows of
    # unit norm make the similarity matrix exactly these rows.
    ref = np.eye(4, dtype=np.float32)
    q = np.array([[1.0, 0.0, 0.0, 0.0],
                  [0.0, 1.0, 0.0, 0.0],
                  [0.0, 0.0, 0.6, 0.8],  # frame 2 is at place 2 but looks more like place 3
                  [0.0, 0.0, 0.0, 1.0]], dtype=np.float32)
    single = SingleFrame()
    single.fit(ref)
    assert single.match_topk(q, k=1).idx[:, 0].tolist() == [0, 1, 3, 3]
    rec = DiagonalMatch(ds=2)
    rec.fit(ref)
    top = rec.match_topk(q, k=1)
    assert top.idx[:, 0].tolist() == [0, 1, 2, 3]
    # (2, 2): (0.6 + 1.0) / 2 beats (2, 3): (0.8 + 0.0) / 2; the confidence is the mean similarity.
    assert top.confidence[2] == pytest.approx(0.8, abs=1e-6)
    assert isinstance(rec, PlaceRecognizer) and rec.name == "diagonal"


def test_causal_edges_use_the_frames_that_exist():
    s = np.arange(1.0, 21.0).reshape(4, 5) / 20.0  # distinct entries, so a wrong term shows
    out = diagonal_means(s, ds=3)
    np.testing.assert_allclose(out[0], s[0], atol=1e-6)  # first query frame: one term, as single frame
    assert out[1, 0] == pytest.approx(s[1, 0])  # reference place -1 does not exist
    assert out[1, 3] == pytest.approx((s[1, 3] + s[0, 2]) / 2)
    assert out[2, 1] == pytest.approx((s[2, 1] + s[1, 0]) / 2)
    assert out[3, 4] == pytest.approx((s[3, 4] + s[2, 3] + s[1, 2]) / 3)  # a full window: ds terms
    np.testing.assert_allclose(out, _brute_force(s, 3), atol=1e-6)
    # Windows end at the query: later frames never change earlier rows.
    later = s.copy()
    later[2:] = 0.0
    np.testing.assert_allclose(diagonal_means(later, ds=3)[:2], out[:2], atol=1e-7)
    # ds longer than the traversal and than the reference: still the definition.
    np.testing.assert_allclose(diagonal_means(s, ds=9), _brute_force(s, 9), atol=1e-6)
    np.testing.assert_allclose(diagonal_means(s, ds=1), s, atol=1e-7)


def test_rows_of_a_slice_need_the_frames_before_them():
    s = np.random.default_rng(0).random((10, 7))
    full = diagonal_means(s, ds=4)
    np.testing.assert_allclose(diagonal_means(s[3:], ds=4, first_row=3, out_rows=(6, 10)), full[6:], atol=1e-6)
    with pytest.raises(ValueError, match="do not cover"):
        diagonal_means(s[4:], ds=4, first_row=4, out_rows=(6, 10))


def test_query_agrees_with_the_streamed_batch_path(rng):
    ref = rng.standard_normal((50, 16)).astype(np.float32)
    qry = ref[5:45] + 0.8 * rng.standard_normal((40, 16)).astype(np.float32)
    ds = 5
    rec = DiagonalMatch(ds=ds, block_rows=7)  # blocks that do not divide the 40 query frames
    rec.fit(ref)
    scores = rec.match(qry)
    whole = DiagonalMatch(ds=ds, block_rows=1000)
    whole.fit(ref)
    np.testing.assert_allclose(scores, whole.match(qry), atol=1e-6)
    sim = (qry / np.linalg.norm(qry, axis=1, keepdims=True)) @ (ref / np.linalg.norm(ref, axis=1, keepdims=True)).T
    np.testing.assert_allclose(scores, _brute_force(sim, ds), atol=1e-5)
    blocks = list(score_blocks(rec, qry))  # what the route filter consumes
    assert [a for a, _ in blocks] == list(range(0, 40, 7))
    np.testing.assert_allclose(np.concatenate([b for _, b in blocks]), scores, atol=0)
    top = rec.match_topk(qry, k=3)
    np.testing.assert_array_equal(top.idx[:, 0], np.argmax(scores, axis=1))
    for k in range(len(qry)):
        m = rec.query(QueryWindow(qry[max(0, k - ds + 1) : k + 1], None, k))
        assert (m.query_idx, m.ref_idx) == (k, int(top.idx[k, 0]))
        assert m.score == pytest.approx(float(top.confidence[k]), abs=1e-6)
    # A longer window: only its last ds frames count.
    m = rec.query(QueryWindow(qry[:30], None, 29))
    assert m.ref_idx == int(top.idx[29, 0]) and m.score == pytest.approx(float(top.confidence[29]), abs=1e-6)


def test_ds_one_is_single_frame_and_bad_input_is_refused(rng):
    ref, qry = rng.standard_normal((20, 8)), rng.standard_normal((12, 8))
    rec, single = DiagonalMatch(ds=1), SingleFrame()
    rec.fit(ref)
    single.fit(ref)
    np.testing.assert_allclose(rec.match(qry), single.match(qry), atol=1e-6)
    with pytest.raises(ValueError, match="ds"):
        DiagonalMatch(ds=0)
    with pytest.raises(RuntimeError, match="fit"):
        DiagonalMatch(ds=3).match(qry)
    with pytest.raises(ValueError, match="dimension"):
        rec.match(qry[:, :4])
    pca = DiagonalMatch(ds=3, pca=4)
    pca.fit(ref)
    assert pca.match(qry).shape == (12, 20)  # raw-dimension queries are projected like the reference


def test_registered_for_slam_vpr_and_slam_run():
    from slam.pipeline.recognition import make_recognizer
    from slam.vpr_run import METHODS, build_recognizer

    assert "diagonal" in METHODS
    for rec in (make_recognizer("diagonal", 5, {"block_rows": 64}), build_recognizer("diagonal", 5, None, {})):
        assert isinstance(rec, DiagonalMatch) and rec.ds == 5


def test_slam_vpr_cli_runs_the_diagonal_method_on_the_generated_town(tmp_path):
    from slam.cli import main

    out = tmp_path / "out"
    args = ["vpr", "-r", "synthetic-day", "-q", "synthetic-night", "-m", "diagonal", "--ds", "3",
            "--frames", "16", "--no-cache", "--no-plots", "-o", str(out), "--quiet"]
    assert main(args) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "diagonal" and m["ds"] == 3 and m["frames"] == 16 and m["positions"] == "none"
    assert 0.0 <= m["auc"] <= m["recall_at_1"] <= 1.0
    assert len((out / "matches.csv").read_text().splitlines()) == 1 + 16 * 5  # top 5 per query


def test_topk_breaks_ties_by_the_lower_index_whatever_k():
    """A row of equal best scores (a black tunnel frame scores 0 everywhere) names the same place
    for k = 1 (argmax) and k > 1 (argpartition's order before): the lowest index first."""
    from loop_closure.matching import topk_rows

    row = np.zeros((1, 1000))
    row[0, [700, 3, 500]] = 1.0
    assert topk_rows(row, 1)[0].tolist() == [[3]]
    assert topk_rows(row, 3)[0].tolist() == [[3, 500, 700]]
    assert topk_rows(row, 5)[0][0, :3].tolist() == [3, 500, 700]
