"""SeqSLAM: the constant-velocity search finds a diagonal that single frames cannot."""

from __future__ import annotations

import numpy as np
import pytest

from loop_closure.base import PlaceRecognizer, QueryWindow
from loop_closure.matching import move_offsets, offset_patterns
from loop_closure.seqslam import SeqSLAM, enhance_contrast, openseqslam_patchnorm, trajectories, SeqSLAMParams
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


def test_causal_search_finds_the_diagonal_too(rng):
    d, truth = _diagonal_problem(rng)
    top = SeqSLAM(ds=10, vmin=0.8, vmax=1.5, vskip=0.05, window="causal", velocities="vskip").match_difference(d, k=1)
    assert np.mean(np.abs(top.idx[9:, 0] - truth[9:]) <= 1) > 0.95


def test_centred_window_sees_the_frames_after_the_query(rng):
    # A diagonal that exists only from query frame 60 on: the centred window (ds + 1 = 11 frames,
    # 5 after the query) finds it from frame 58 (4 frames of it in view), the causal one (the 10
    # frames ending at the query) has nothing to go on before frame 60 and needs until ~63.
    m, n = 100, 300
    d = rng.uniform(0.6, 1.0, (m, n)).astype(np.float32)
    truth = 50 + np.arange(m)
    d[60:, :][np.arange(40), truth[60:]] = rng.uniform(0.0, 0.2, 40)
    cen = SeqSLAM(ds=10).match_difference(d, k=1)
    cau = SeqSLAM(ds=10, window="causal").match_difference(d, k=1)
    hit = lambda t, sl: np.abs(t.idx[sl, 0] - truth[sl]) <= 1
    assert hit(cen, slice(58, 100)).all()
    assert not hit(cau, slice(50, 60)).any() and hit(cau, slice(64, 100)).all()


def test_query_searches_causally(rng):
    ref = rng.normal(size=(150, 16)).astype(np.float32)
    q = ref[40:70] + rng.normal(scale=0.8, size=(30, 16)).astype(np.float32)
    s = SeqSLAM(ds=6)
    s.fit(ref)
    causal = SeqSLAM(ds=6, window="causal")
    causal.fit(ref)
    top = causal.match_topk(q, k=1)
    pm = s.query(QueryWindow(q, None, 29))
    assert pm.ref_idx == top.idx[-1, 0] == 69
    assert pm.score == pytest.approx(top.confidence[-1])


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


def test_openseqslam_velocities_are_whole_frame_moves():
    # OpenSeqSLAM (pySeqSLAM): v = move / ds for move = floor(vmin ds) .. floor(vmax ds), over ds + 1 frames
    np.testing.assert_array_equal(move_offsets(2, 0.8, 1.2), [[0, 0, 1], [0, 1, 2]])  # v = 0.5, 1
    assert move_offsets(10, 0.8, 1.2).shape == (5, 11)  # v = 0.8 .. 1.2
    assert move_offsets(20, 0.8, 1.2).shape == (9, 21)  # step 0.05, not vskip
    q, r = trajectories(3, SeqSLAMParams())  # ds 3 -> 4 (even), 5 frames centred on the query
    np.testing.assert_array_equal(q, [-2, -1, 0, 1, 2])
    assert np.all(r[:, 2] == 0)  # anchored at the query frame
    np.testing.assert_array_equal(r[-1], [-2, -1, 0, 1, 2])  # v = 1


def _original_patchnorm(img: np.ndarray) -> np.ndarray:
    """pySeqSLAM's patchNormalize on one float image (H, W), patch by patch, as its code does it."""
    out = img.copy()
    for i in range(0, img.shape[0], 8):
        for j in range(0, img.shape[1], 8):
            pp = img[i : i + 8, j : j + 8].flatten("F")
            with np.errstate(divide="ignore", invalid="ignore"):
                z = 127 + np.round((pp - np.mean(pp)) / np.std(pp, ddof=1))
            out[i : i + 8, j : j + 8] = z.reshape(8, 8)  # (its reshape transposes the patch)
    return out


def test_openseqslam_patchnorm_matches_the_original(rng):
    rgb = rng.integers(0, 256, (3, 16, 32, 3)).astype(np.uint8)
    rgb[0, :8, :8] = 0  # flat black patch (a tunnel): 0/0 in the original
    rgb[1, 8:, 8:16] = 173  # flat grey patch
    rgb[2, :8, 16:24] = np.array([10, 20, 30], np.uint8)  # flat, coloured
    d = openseqslam_patchnorm(rgb)
    assert d.shape == (3, 512)
    grey = 0.2989 * rgb[..., 0] + 0.5870 * rgb[..., 1] + 0.1140 * rgb[..., 2]
    for k in range(3):
        ref = _original_patchnorm(grey[k])
        ref = np.where(np.isfinite(ref), ref, 0.0)  # its uint8 store turns NaN into 0
        got = d[k].reshape(16, 32) + 127
        for i in range(0, 16, 8):
            for j in range(0, 32, 8):
                np.testing.assert_array_equal(got[i : i + 8, j : j + 8].T, ref[i : i + 8, j : j + 8])
    assert np.all(d[0, :8] == -127)  # the black patch
    assert np.all(np.abs(d[1:, :8]) <= 8)  # non-flat patches: rounded z-scores


def test_bad_input():
    s = SeqSLAM(ds=3)
    with pytest.raises(RuntimeError, match="fit"):
        s.match(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="metric"):
        SeqSLAM(ds=3, metric="hamming")
    with pytest.raises(ValueError, match="window"):
        SeqSLAM(ds=3, window="future")
    with pytest.raises(ValueError, match="multiples"):
        openseqslam_patchnorm(np.zeros((2, 10, 16)))
    s.fit(np.zeros((10, 4)))
    with pytest.raises(ValueError, match="dimension"):
        s.match(np.zeros((4, 3)))
    sf = SingleFrame()
    with pytest.raises(ValueError, match="NaN"):
        sf.fit(np.full((3, 2), np.nan))
