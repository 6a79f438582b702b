"""DeepSeqSLAM's live query: one streamed window state per frame gives the numbers of the exact
batch computation (``match_topk`` over the whole traversal, ``model.window_states``)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

torch.set_num_threads(1)

from loop_closure.base import QueryWindow  # noqa: E402
from loop_closure.deepseqslam import DeepSeqSLAM  # noqa: E402


def _route(n: int = 60, d: int = 20, seed: int = 0):
    rng = np.random.default_rng(seed)
    desc = np.cumsum(rng.normal(size=(n, d)), axis=0).astype(np.float32)
    xy = np.cumsum(rng.normal(20.0, 5.0, size=(n, 2)), axis=0)
    return desc, (desc + rng.normal(0, 1.0, desc.shape)).astype(np.float32), xy


def _live(rec: DeepSeqSLAM, desc: np.ndarray, xy: np.ndarray | None, frames) -> list:
    """Query windows as a localization session builds them: the last ds frames (fewer at first)."""
    out = []
    for k in frames:
        lo = max(0, k - rec.ds + 1)
        out.append(rec.query(QueryWindow(desc[lo:k + 1], None if xy is None else xy[lo:k + 1], k)))
    return out


@pytest.mark.parametrize("frame", [None, "absolute", "relative"])
def test_streamed_queries_equal_the_batch_match(frame):
    ref, query, xy = _route()
    rec = DeepSeqSLAM(ds=5, hidden=96, whiten=None, seed=1, position_frame=frame, epochs=2, imprint=True)
    rec.fit(ref, None if frame is None else xy)
    pos = None if frame is None else xy + 3.0
    # the exact reference: the whole traversal in one batch (clipped windows = the padded ones),
    # with the motion term off for the first ds - 1 windows as query() has it
    want = rec.match_topk(query, pos, k=1)
    got = _live(rec, query, pos, range(len(query)))
    np.testing.assert_array_equal([m.ref_idx for m in got], want.idx[:, 0])
    np.testing.assert_allclose([m.score for m in got], want.confidence, rtol=1e-4, atol=1e-6)
    stream = rec._inference()._stream
    if frame == "relative":  # per-window position features: every query recomputes its window
        assert stream is None
    else:
        assert (stream.primed, stream.advanced) == (1, len(query) - 1)


@pytest.mark.parametrize("frame", [None, "absolute"])
def test_streamed_score_rows_are_the_match_rows(frame):
    """QueryWindow.scores: each live query's row of every place's score is match()'s row (what a
    session keeps for its score-matrix plot instead of matching the traversal again)."""
    ref, query, xy = _route()
    rec = DeepSeqSLAM(ds=5, hidden=96, whiten=None, seed=1, position_frame=frame, epochs=2, imprint=True)
    rec.fit(ref, None if frame is None else xy)
    pos = None if frame is None else xy + 3.0
    want = rec.match(query, pos)
    rows = []
    for k in range(len(query)):
        lo = max(0, k - rec.ds + 1)
        m = rec.query(QueryWindow(query[lo:k + 1], None if pos is None else pos[lo:k + 1], k, scores=True))
        assert m.scores is not None and m.scores.shape == (len(ref),) and int(np.argmax(m.scores)) == m.ref_idx
        rows.append(m.scores)
    np.testing.assert_allclose(np.stack(rows), want, rtol=1e-4, atol=1e-6)
    assert rec.query(QueryWindow(query[:5], None if pos is None else pos[:5], 4)).scores is None  # not asked


def test_stream_state_equals_window_states_and_restarts_on_a_jump():
    """The hidden state itself (not only the argmax), a jump in the traversal (re-primed), and a
    refit (new weights: no stale stream)."""
    from loop_closure.deepseqslam.model import input_projection, window_states
    from loop_closure.deepseqslam.windows import window_indices

    ref, query, _ = _route(40, 16, 2)
    rec = DeepSeqSLAM(ds=4, hidden=64, whiten=None, seed=0)
    rec.fit(ref)
    feats = torch.from_numpy(rec._features(query))
    idx = window_indices(len(query), rec.ds)
    with torch.no_grad():
        want = window_states(rec.net, input_projection(rec.net, feats), torch.from_numpy(idx))
    order = list(range(0, 20)) + list(range(30, 40)) + [31, 32]  # a jump ahead, then one back
    stream = rec._inference().stream(rec.ds)
    for k in order:
        raw = query[idx[k]].astype(np.float64)
        h = stream.state(raw, rec._gate_inputs)
        np.testing.assert_allclose(h[0].numpy(), want[k].numpy(), rtol=1e-5, atol=1e-6)
    assert stream.primed == 3  # the start, the jump ahead, the step back
    rec.fit(ref * 2.0 + 1.0)
    assert rec._inference()._stream is None  # a new network, a new cache
    got = _live(rec, query, None, range(len(query)))
    np.testing.assert_array_equal([m.ref_idx for m in got], rec.match_topk(query, k=1).idx[:, 0])


def test_save_load_then_stream(tmp_path):
    ref, query, _ = _route(30, 12, 3)
    rec = DeepSeqSLAM(ds=3, hidden=48, whiten=None, seed=0)
    rec.fit(ref)
    rec.save(tmp_path / "m.pt")
    back = DeepSeqSLAM.load(tmp_path / "m.pt")
    a = _live(rec, query, None, range(len(query)))
    b = _live(back, query, None, range(len(query)))
    assert [m.ref_idx for m in a] == [m.ref_idx for m in b]
    np.testing.assert_allclose([m.score for m in a], [m.score for m in b], rtol=1e-6)


def test_imprinted_slots_recurrence_is_a_gather_with_the_dense_numbers():
    """An imprinted (0-epoch) network's recurrence is a shift of one frame's units per step: the
    prepared LSTM detects it (``hh_gather``) and replaces the (H, 4H) product by a gather, with the
    dense product's numbers exactly (its non-zeros are powers of two); a trained one stays dense."""
    import dataclasses

    from loop_closure.deepseqslam.model import prepare_lstm, window_states

    ref, query, _ = _route(n=50, d=24)
    rec = DeepSeqSLAM(ds=4, hidden=64, seed=2, epochs=0, imprint=True)  # default slots layout
    rec.fit(ref)
    net = rec.net
    prep = prepare_lstm(net)
    assert prep.hh_gather is not None and len(prep.hh_gather[0]) == net.cfg.hidden
    dense = dataclasses.replace(prep, hh_gather=None)
    xp = torch.randn(30, 4 * net.cfg.hidden)
    idx = torch.arange(27)[:, None] + torch.arange(4)[None, :]
    assert torch.equal(window_states(net, xp, idx, prep=prep), window_states(net, xp, idx, prep=dense))
    shuffled = idx[torch.randperm(len(idx), generator=torch.Generator().manual_seed(0))]  # the gathered-rows path
    assert torch.equal(window_states(net, xp, shuffled, prep=prep), window_states(net, xp, shuffled, prep=dense))
    # the live stream with the gather gives the batch match's places
    want = rec.match_topk(query, None, k=1)
    np.testing.assert_array_equal([m.ref_idx for m in _live(rec, query, None, range(len(query)))], want.idx[:, 0])
    trained = DeepSeqSLAM(ds=4, hidden=64, seed=2, epochs=2, imprint=True)
    trained.fit(ref)
    assert prepare_lstm(trained.net).hh_gather is None
