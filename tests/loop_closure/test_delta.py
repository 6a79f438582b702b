"""Delta Descriptors on a known signal, and single-frame retrieval."""

from __future__ import annotations

import numpy as np
import pytest

from loop_closure.delta import DeltaDescriptors, delta_descriptors
from loop_closure.single import SingleFrame


def test_centred_delta_of_a_ramp_and_its_zero_padded_ends():
    t = np.arange(50, dtype=np.float64)
    x = np.c_[2.0 * t, -t, np.full(50, 7.0)] + 1.0
    d = delta_descriptors(x, 6)  # the authors' np.convolve(.., "same"): frames t-3 .. t+2
    np.testing.assert_allclose(d[3:48], np.tile([6.0, -3.0, 0.0], (45, 1)), atol=1e-5)
    # Frame 0: (frames 0..2 minus nothing) / 3, the traversal is zero-padded
    np.testing.assert_allclose(d[0], x[:3].sum(axis=0) / 3.0, rtol=1e-6)
    # ... and the last frame: newer = frame 49 and two zeros, older = frames 46..48
    np.testing.assert_allclose(d[49], (x[49] - x[46:49].sum(axis=0)) / 3.0, rtol=1e-6)


def test_centred_delta_odd_window_and_zero_sum_rows():
    # L = 5: +2/5 on the 2 newest frames of the window t-2 .. t+2, -2/5 on the 3 before, as the
    # authors' kernel does (it does not sum to 0 for odd L).
    x = np.arange(20, dtype=np.float64)[:, None] ** 2
    d = delta_descriptors(x, 5)[:, 0]
    t = 10
    assert d[t] == pytest.approx(0.4 * (x[t + 2, 0] + x[t + 1, 0]) - 0.4 * x[t - 2 : t + 1, 0].sum())
    # A delta whose entries sum to exactly 0 is replaced by the raw descriptor (their test is
    # f.sum() == 0, which also catches non-zero deltas like [1, -1]).
    y = np.c_[np.arange(10.0), -np.arange(10.0)]
    dy = delta_descriptors(y, 2)
    np.testing.assert_array_equal(dy[1:], y[1:])
    assert np.all(dy[0] == y[0])  # frame 0 minus the zero padding sums to 0 as well


def test_causal_delta_of_a_ramp_is_its_slope_times_half_window():
    t = np.arange(50, dtype=np.float64)
    x = np.c_[2.0 * t, -t, np.full(50, 7.0)]
    d = delta_descriptors(x, 6, mode="causal")
    # mean of the newest 3 minus the 3 before: slope * 3
    np.testing.assert_allclose(d[10:], np.tile([6.0, -3.0, 0.0], (40, 1)), atol=1e-5)
    # Frame 0 has no past (repeated backwards): delta 0 -> the raw descriptor is used.
    np.testing.assert_allclose(d[0], x[0])


def test_delta_of_a_step_is_a_box():
    x = np.zeros((30, 1))
    x[15:] = 1.0
    d = delta_descriptors(x, 4, mode="causal")[:, 0]
    # h = 2: the step is seen at frames 15..17 with weights 1/2, 1, 1/2; where the delta is
    # all zero (before and after) the raw descriptor stands in, as the authors' code does.
    np.testing.assert_allclose(d[13:21], [0.0, 0.0, 0.5, 1.0, 0.5, 1.0, 1.0, 1.0])


def test_delta_matches_changes_not_appearance(rng):
    # Reference and query share the *changes* over time, but the query has a large constant
    # appearance offset (season) that defeats single-frame cosine retrieval.
    n, dim = 200, 40
    walk = np.cumsum(rng.normal(size=(n, dim)), axis=0)
    ref = walk + 5.0 * rng.normal(size=dim)
    qidx = np.arange(30, 130)
    query = walk[qidx] + 60.0 * rng.normal(size=dim) + rng.normal(scale=0.3, size=(100, dim))
    delta = DeltaDescriptors(ds=4)
    delta.fit(ref)
    top = delta.match_topk(query, k=1)
    single = SingleFrame()
    single.fit(ref)
    s_top = single.match_topk(query, k=1)
    d_ok = np.mean(np.abs(top.idx[4:, 0] - qidx[4:]) <= 1)
    s_ok = np.mean(np.abs(s_top.idx[4:, 0] - qidx[4:]) <= 1)
    assert d_ok > 0.9 and s_ok < 0.5
    full = delta.match(query)
    np.testing.assert_array_equal(full.argmax(1), top.idx[:, 0])


def test_delta_modes_agree_away_from_the_ends(rng):
    # The two modes differ only by where the window sits (a shift of L/2 - 1 frames for even L),
    # so they match the same places away from the traversal's ends.
    walk = np.cumsum(rng.normal(size=(200, 24)), axis=0)
    q = walk[30:150] + rng.normal(scale=0.5, size=(120, 24))
    a, b = DeltaDescriptors(ds=6), DeltaDescriptors(ds=6, mode="causal")
    a.fit(walk), b.fit(walk)
    ia, ib = a.match_topk(q, k=1).idx[8:-8, 0], b.match_topk(q, k=1).idx[8:-8, 0]
    assert np.mean(ia == np.arange(30, 150)[8:-8]) > 0.9 and np.mean(ia == ib) > 0.9
    with pytest.raises(ValueError, match="mode"):
        DeltaDescriptors(ds=4, mode="future")


def test_sequential_delta_and_blocks(rng):
    walk = np.cumsum(rng.normal(size=(150, 16)), axis=0)
    q = walk[20:100] + rng.normal(scale=1.0, size=(80, 16))
    a = DeltaDescriptors(ds=5, sequential=True, block_rows=9)
    b = DeltaDescriptors(ds=5, sequential=True, block_rows=500)
    a.fit(walk), b.fit(walk)
    ta, tb = a.match_topk(q, k=3), b.match_topk(q, k=3)
    np.testing.assert_array_equal(ta.idx, tb.idx)
    assert np.mean(ta.idx[8:, 0] == np.arange(20, 100)[8:]) > 0.9


def test_single_frame_cosine():
    ref = np.eye(4, dtype=np.float32)
    s = SingleFrame()
    s.fit(ref * 3.0)
    top = s.match_topk(np.array([[0, 0, 2.0, 0.1]]), k=2)
    assert top.idx[0, 0] == 2 and top.confidence[0] > 0.99


def test_pca_projection_and_reduced_matching(rng):
    from sklearn.decomposition import PCA

    from loop_closure.matching import PCAProjection

    x = (rng.normal(size=(400, 6)) @ rng.normal(size=(6, 30))).astype(np.float32)  # rank 6 in 30-d
    p = PCAProjection.fit(x, 6)
    q = PCA(6).fit(x)
    np.testing.assert_allclose(np.abs(np.sum(p.components * q.components_, axis=1)), 1.0, atol=1e-4)
    full, reduced = SingleFrame(), SingleFrame(pca=6)
    full.fit(x), reduced.fit(x)
    query = x[::7] + 0.01 * rng.normal(size=x[::7].shape).astype(np.float32)
    np.testing.assert_array_equal(reduced.match_topk(query, k=1).idx, full.match_topk(query, k=1).idx)


@pytest.mark.parametrize("mode", ["centred", "causal"])
@pytest.mark.parametrize("sequential", [False, True])
def test_live_query_matches_the_causal_batch(mode, sequential):
    """A live window has no future frames: the centred mode's query used to zero-pad them (R@1 0.015
    against 1.0 in batch), the sequential one to see only ds frames (0.12). Now the query is the
    causal batch's top-1 on every frame whose window holds ``live_frames``."""
    from loop_closure.base import QueryWindow

    rng = np.random.default_rng(0)
    ref = np.cumsum(rng.normal(size=(200, 64)), 0).astype(np.float32)
    qry = (ref + 0.3 * rng.normal(size=ref.shape)).astype(np.float32)
    rec = DeltaDescriptors(ds=10, mode=mode, sequential=sequential)
    rec.fit(ref)
    causal = DeltaDescriptors(ds=10, mode="causal", sequential=sequential)
    causal.fit(ref)
    batch = causal.match(qry).argmax(axis=1)
    n = rec.live_frames
    assert n == (19 if sequential else 10)
    live = np.array([rec.query(QueryWindow(qry[max(0, k - n + 1):k + 1], None, k)).ref_idx for k in range(200)])
    assert (live[n - 1:] == batch[n - 1:]).all()
    assert (live == np.arange(200)).mean() > 0.95
    if sequential:
        with pytest.raises(ValueError, match="needs 19 frames"):
            rec.query(QueryWindow(qry[90:100], None, 99))
