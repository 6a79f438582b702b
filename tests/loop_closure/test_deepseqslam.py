"""DeepSeqSLAM: learns a tiny traversal, save/load round trip, resumable training."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

torch.set_num_threads(1)  # tiny nets: extra threads only add contention on shared cores

from loop_closure.base import PlaceRecognizer, QueryWindow  # noqa: E402
from loop_closure.deepseqslam import DeepSeqSLAM  # noqa: E402


def _traversal(n: int = 40, d: int = 24, seed: int = 0) -> np.ndarray:
    """(n, d) descriptors of a route: a random walk, so neighbouring places look alike."""
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(size=(n, d)), axis=0).astype(np.float32)


def _small(**kw) -> DeepSeqSLAM:
    base = dict(ds=3, hidden=64, epochs=40, lr=1e-2, batch_size=16, whiten=None, seed=1)
    return DeepSeqSLAM(**{**base, **kw})


def test_overfits_tiny_traversal_to_full_train_accuracy():
    desc = _traversal()
    m = _small(epochs=80, hidden=128, imprint=False, integrator_init=0.0)  # plain cross-entropy
    assert isinstance(m, PlaceRecognizer)
    res = m.fit(desc)
    assert res.train_accuracy == 1.0
    top = m.match_topk(desc, k=3)
    assert np.array_equal(top.idx[:, 0], np.arange(len(desc)))
    scores = m.match(desc)
    assert scores.shape == (len(desc), len(desc))
    np.testing.assert_allclose(scores.sum(axis=1), 1.0, rtol=1e-4)  # softmax probabilities
    match = m.query(QueryWindow(desc[10:13], None, 12))
    assert (match.query_idx, match.ref_idx) == (12, 12) and 0 < match.score <= 1


def test_imprinted_start_names_places_without_gradient_epochs():
    desc = _traversal(60, 32)
    m = DeepSeqSLAM(ds=4, hidden=128, whiten=None, seed=2)  # the default recipe: imprint, 0 epochs
    assert m.settings.imprint and m.settings.epochs == 0
    res = m.fit(desc)
    assert res.train_accuracy == 1.0 and res.history == []
    noisy = desc + np.random.default_rng(5).normal(0, 1.0, desc.shape).astype(np.float32)
    top = m.match_topk(noisy, k=1)
    assert np.mean(np.abs(top.idx[:, 0] - np.arange(60)) <= 1) >= 0.9
    gps = DeepSeqSLAM(ds=2, position_frame="absolute")
    assert gps.settings.imprint and gps.settings.epochs == 0 and gps.settings.position_gain > 0
    assert gps.settings.position_scale == 1.0  # the paper's [-1, 1]


def test_learns_with_relative_positions_and_is_translation_invariant():
    desc = _traversal(30, 16)
    rng = np.random.default_rng(3)
    xy = np.cumsum(rng.normal(100, 30, size=(30, 2)), axis=0)
    m = _small(position_frame="relative", epochs=30)
    m.fit(desc, xy)
    a = m.match(desc, xy)
    b = m.match(desc, xy + np.array([5e4, -3e4]))
    np.testing.assert_allclose(a, b, atol=1e-5)
    with pytest.raises(ValueError, match="positions"):
        m.match(desc)


def test_save_load_round_trip_gives_identical_scores(tmp_path):
    desc = _traversal(30, 16)
    m = _small(epochs=5, whiten=8)
    m.fit(desc)
    m.save(tmp_path / "m.pt")
    m2 = DeepSeqSLAM.load(tmp_path / "m.pt")
    assert m2.ds == m.ds and m2.settings.whiten == 8
    q = desc + np.random.default_rng(0).normal(0, 0.5, desc.shape).astype(np.float32)
    np.testing.assert_array_equal(m.match(q), m2.match(q))


def test_training_resumes_from_checkpoint_and_matches_an_uninterrupted_run(tmp_path):
    desc = _traversal(30, 16)
    full = _small(epochs=4)
    full.fit(desc)
    first = _small(epochs=2, checkpoint_dir=tmp_path)
    r1 = first.fit(desc)
    assert r1.epochs == 2 and (tmp_path / "epoch_002.pt").exists() and (tmp_path / "last.pt").exists()
    resumed = _small(epochs=4, checkpoint_dir=tmp_path, resume=True)
    r2 = resumed.fit(desc)
    assert r2.epochs == 4 and len(r2.history) == 4
    assert r2.history[:2] == r1.history
    for p, q in zip(full.net.parameters(), resumed.net.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    # only the newest epoch checkpoints are kept (3 by default), plus last.pt
    assert sorted(p.name for p in tmp_path.glob("*.pt")) == ["epoch_002.pt", "epoch_003.pt", "epoch_004.pt", "last.pt"]


def test_bad_inputs_are_clear_errors():
    m = _small()
    with pytest.raises(RuntimeError, match="fit"):
        m.match(_traversal())
    with pytest.raises(ValueError, match="positions given"):
        m.fit(_traversal(), np.zeros((40, 2)))
    with pytest.raises(ValueError, match="augmented"):
        m.fit(_traversal(), augmented=np.zeros((2, 5, 24), np.float32))


def _route(n: int, seed: int = 0) -> np.ndarray:
    """(n, 2) metres: a curvy track with ~240 m steps (Nordland's frame spacing) over ~n/4 km."""
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.normal(0, 0.3, n))
    step = rng.uniform(180, 300, n)
    return np.cumsum(np.stack([step * np.cos(heading), step * np.sin(heading)], 1), axis=0) + [4.0e5, 7.3e6]


@pytest.mark.parametrize("scale", [1.0, 1000.0])
def test_gt_positions_name_the_place_at_any_position_scale(scale):
    n = 80
    desc, xy = _traversal(n, 24, seed=4), _route(n)
    m = DeepSeqSLAM(ds=3, hidden=256, whiten=None, seed=3, position_frame="absolute", position_scale=scale)
    res = m.fit(desc, xy)
    assert res.train_accuracy == 1.0 and res.epochs == 0
    noise = np.random.default_rng(6).normal(0, 20.0, xy.shape)
    top = m.match_topk(desc, xy + noise, k=1)
    assert np.array_equal(top.idx[:, 0], np.arange(n))
    # Another season: appearance unrelated to the reference; only the position can name the place.
    other = _traversal(n, 24, seed=99)
    top = m.match_topk(other, xy + noise, k=1)
    assert np.mean(np.abs(top.idx[:, 0] - np.arange(n)) <= 3) == 1.0


def test_without_position_steps_gt_positions_barely_help():
    n = 80
    desc, xy = _traversal(n, 24, seed=4), _route(n)
    m = DeepSeqSLAM(ds=3, hidden=256, whiten=None, seed=3, position_frame="absolute", position_gain=0.0)
    m.fit(desc, xy)
    top = m.match_topk(_traversal(n, 24, seed=99), xy, k=1)
    assert np.mean(np.abs(top.idx[:, 0] - np.arange(n)) <= 3) < 0.5


@pytest.mark.parametrize("positions", [False, True])
def test_fast_window_inference_equals_torch_lstm(positions):
    """model.window_states / head_topk (the streamed matcher) give nn.LSTM's numbers."""
    from loop_closure.deepseqslam.model import head_topk, input_projection, window_states
    from loop_closure.deepseqslam.train import build_inputs
    from loop_closure.deepseqslam.windows import window_indices

    desc = _traversal(n=50, d=16, seed=3)
    xy = np.cumsum(np.random.default_rng(4).normal(size=(50, 2)), axis=0) * 50.0
    m = _small(epochs=3, position_frame="relative" if positions else None, motion_sigma_m=0.0 if positions else None)
    m.fit(desc, xy if positions else None)
    feats = m._features(desc)
    idx = window_indices(len(desc), m.ds)
    x = build_inputs(feats[None], idx, None, xy[idx] if positions else None, m.norm)
    with torch.no_grad():
        out, _ = m.net.lstm(torch.from_numpy(x))
        logits = m.net.head(out[:, -1])
        pos = torch.from_numpy(m.norm(xy[idx])) if positions else None
        h = window_states(m.net, input_projection(m.net, torch.from_numpy(feats)), torch.from_numpy(idx), pos)
        np.testing.assert_allclose(h.numpy(), out[:, -1].numpy(), atol=1e-5)
        # windows past the start read consecutive rows (the in-place path): same numbers
        full = slice(m.ds - 1, None)
        h2 = window_states(m.net, input_projection(m.net, torch.from_numpy(feats)), torch.from_numpy(idx[full]),
                           None if pos is None else pos[full])
        np.testing.assert_allclose(h2.numpy(), out[full, -1].numpy(), atol=1e-5)
        i, p = head_topk(m.net, h, 3)
    prob = torch.softmax(logits, dim=1)
    ref_p, ref_i = prob.topk(3, dim=1)
    np.testing.assert_array_equal(i.numpy(), ref_i.numpy())
    np.testing.assert_allclose(p.numpy(), ref_p.numpy(), rtol=1e-4, atol=1e-6)
    top = m.match_topk(desc, xy if positions else None, k=1)
    np.testing.assert_allclose(top.confidence, prob.max(dim=1).values.numpy(), rtol=1e-4)


def test_streamed_head_softmax_equals_full_softmax():
    """head_topk's chunked online softmax: any chunk size, a bias and extra logits give
    torch.softmax's top-k over the whole row."""
    from loop_closure.deepseqslam.model import DeepSeqNet, ModelConfig, head_topk

    torch.manual_seed(0)
    net = DeepSeqNet(ModelConfig(descriptor_dim=8, position_dim=0, hidden=16, places=300)).eval()
    with torch.no_grad():
        net.head.weight.mul_(20.0)  # peaked rows: the running max moves between chunks
    h = torch.randn(9, 16)
    extra = torch.randn(9, 300) * 3.0
    for bias in (False, True):
        with torch.no_grad():
            net.head.bias.copy_(torch.randn(300) if bias else torch.zeros(300))
            prob = torch.softmax(net.head(h) + extra, dim=1)
        ref_p, ref_i = prob.topk(4, dim=1)
        for chunk in (1, 5, 128, 300, 4096):
            i, p = head_topk(net, h, 4, extra, chunk=chunk)
            np.testing.assert_array_equal(i.numpy(), ref_i.numpy())
            np.testing.assert_allclose(p.numpy(), ref_p.numpy(), rtol=1e-5, atol=1e-7)
        blocked = extra.clone()
        blocked[:, :128] = -float("inf")  # a whole chunk excluded
        with torch.no_grad():
            want = torch.softmax(net.head(h) + blocked, dim=1).topk(2, dim=1)
        got = head_topk(net, h, 2, blocked, chunk=128)
        np.testing.assert_array_equal(got[0].numpy(), want.indices.numpy())
        np.testing.assert_allclose(got[1].numpy(), want.values.numpy(), rtol=1e-5, atol=1e-7)
        for chunk in (5, 128, 4096):  # k = 1 takes the grouped argmax on 128-wide chunks
            i, p = head_topk(net, h, 1, extra, chunk=chunk)
            np.testing.assert_array_equal(i[:, 0].numpy(), ref_i[:, 0].numpy())
            np.testing.assert_allclose(p[:, 0].numpy(), ref_p[:, 0].numpy(), rtol=1e-5)

