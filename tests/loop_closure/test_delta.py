"""Delta Descriptors on a known signal, and single-frame retrieval."""

from __future__ import annotations

import numpy as np

from loop_closure.delta import DeltaDescriptors, delta_descriptors
from loop_closure.single import SingleFrame


def test_delta_of_a_ramp_is_its_slope_times_half_window():
    t = np.arange(50, dtype=np.float64)
    x = np.c_[2.0 * t, -t, np.full(50, 7.0)]
    d = delta_descriptors(x, 6)
    # mean of the newest 3 minus the 3 before: slope * 3
    np.testing.assert_allclose(d[10:], np.tile([6.0, -3.0, 0.0], (40, 1)), atol=1e-5)
    # Frame 0 has no past (repeated backwards): delta 0 -> the raw descriptor is used.
    np.testing.assert_allclose(d[0], x[0])


def test_delta_of_a_step_is_a_box():
    x = np.zeros((30, 1))
    x[15:] = 1.0
    d = delta_descriptors(x, 4)[:, 0]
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
