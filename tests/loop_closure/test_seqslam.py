"""SeqSLAM: the constant-velocity search finds a diagonal that single frames cannot."""

from __future__ import annotations

import numpy as np
import pytest

from loop_closure.base import PlaceRecognizer, QueryWindow
from loop_closure.matching import offset_patterns
from loop_closure.seqslam import SeqSLAM, enhance_contrast
from loop_closure.single import SingleFrame


def _diagonal_problem(rng, m=120, n=300, v=1.25, start=40, distractors=6):
    """Difference matrix (m, n): uniform noise, a low band along j = start + floor(v * i), and in
    every row a few random cells even lower than the band, so that no single frame is reliable.

    The band is 2 cells wide because a straight trajectory at a non-integer velocity and the
    floor()ed diagonal can differ by one cell.
    """
    d = rng.uniform(0.6, 1.0, (m, n)).astype(np.float32)
    truth = start + np.floor(v * np.arange(m)).astype(int)
    rows = np.arange(m)
    for c in (truth, np.minimum(truth + 1, n - 1)):
        d[rows, c] = rng.uniform(0.0, 0.2, m)
    for _ in range(distractors):
        d[rows, rng.integers(0, n, m)] = rng.uniform(0.0, 0.1, m)
    return d, truth


def test_finds_diagonal_with_velocity_other_than_one(rng):
    d, truth = _diagonal_problem(rng)
    single_ok = np.mean(np.abs(np.argmin(d, axis=1) - truth) <= 1)
    top = SeqSLAM(ds=10, vmin=0.8, vmax=1.5, vskip=0.05, block_rows=32).match_difference(d, k=3)
    ok = np.abs(top.idx[9:, 0] - truth[9:]) <= 1  # full windows only
    assert single_ok < 0.2  # the frames alone are misled by the distractors
    assert ok.mean() > 0.95
    # Confident where right: ratio-test confidence of correct matches beats the wrong ones.
    assert top.confidence[9:][ok].mean() > 0.1


def test_velocity_one_cannot_follow_a_faster_diagonal(rng):
    d, truth = _diagonal_problem(rng, v=1.5)
    fast = SeqSLAM(ds=10, vmin=1.4, vmax=1.6, vskip=0.1).match_difference(d, k=1)
    slow = SeqSLAM(ds=10, vmin=1.0, vmax=1.0, vskip=0.1).match_difference(d, k=1)
    hit = lambda t: np.mean(np.abs(t.idx[9:, 0] - truth[9:]) <= 1)
    assert hit(fast) > 0.95 > 0.5 > hit(slow)


def test_blocks_do_not_change_the_result(rng):
    d, _ = _diagonal_problem(rng, m=90, n=200)
    a = SeqSLAM(ds=6, block_rows=7).match_difference(d, k=4)
    b = SeqSLAM(ds=6, block_rows=1000).match_difference(d, k=4)
    np.testing.assert_array_equal(a.idx, b.idx)
    np.testing.assert_allclose(a.confidence, b.confidence, atol=1e-5)


def test_descriptor_path_matches_scores_and_query(rng):
    ref = rng.normal(size=(200, 32)).astype(np.float32)
    qidx = 20 + np.arange(60)
    q = ref[qidx] + rng.normal(scale=1.5, size=(60, 32)).astype(np.float32)
    s = SeqSLAM(ds=8, metric="euclidean", block_rows=16)
    assert isinstance(s, PlaceRecognizer)
    s.fit(ref)
    top = s.match_topk(q, k=5)
    full = s.match(q)
    np.testing.assert_array_equal(np.argmax(full, axis=1), top.idx[:, 0])
    assert np.mean(top.idx[7:, 0] == qidx[7:]) > 0.95
    pm = s.query(QueryWindow(q[-8:], None, 59))
    assert pm.query_idx == 59 and pm.ref_idx == qidx[-1]


def test_contrast_enhancement_is_a_local_zscore():
    d = np.arange(30, dtype=np.float32)[None, :] ** 1.5
    e = enhance_contrast(d, 10)
    w = d[0, 10:21]
    assert e[0, 15] == pytest.approx((d[0, 15] - w.mean()) / w.std(ddof=1), rel=1e-5)
    assert np.all(np.isfinite(enhance_contrast(np.ones((2, 20), np.float32), 10)))  # flat: no NaN


def test_offset_patterns_deduplicate_velocities():
    pats = offset_patterns(2, 0.8, 1.2, 0.1)
    np.testing.assert_array_equal(pats, [[0, 0], [0, 1]])
    # over 10 frames v = 1.1 gives the same offsets as v = 1.0 (floor(1.1 * 9) = 9)
    assert offset_patterns(10, 0.8, 1.2, 0.1).shape == (4, 10)
    with pytest.raises(ValueError):
        offset_patterns(5, 1.2, 0.8, 0.1)


def test_bad_input():
    s = SeqSLAM(ds=3)
    with pytest.raises(RuntimeError, match="fit"):
        s.match(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="metric"):
        SeqSLAM(ds=3, metric="hamming")
    s.fit(np.zeros((10, 4)))
    with pytest.raises(ValueError, match="dimension"):
        s.match(np.zeros((4, 3)))
    sf = SingleFrame()
    with pytest.raises(ValueError, match="NaN"):
        sf.fit(np.full((3, 2), np.nan))
