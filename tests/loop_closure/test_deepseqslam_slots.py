"""DeepSeqSLAM's integrator start: the slots layout keeps each frame of a window in its own units."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

torch.set_num_threads(1)

from loop_closure.deepseqslam.model import DeepSeqNet, ModelConfig  # noqa: E402
from loop_closure.deepseqslam.train import integrator_init, window_state_blocks  # noqa: E402


def _net(d: int, hidden: int) -> DeepSeqNet:
    torch.manual_seed(0)
    return DeepSeqNet(ModelConfig(d, 0, hidden, 10)).eval()


def _states(net: DeepSeqNet, x: np.ndarray, ds: int) -> np.ndarray:
    return torch.cat([h for _, _, h in window_state_blocks(net, x, None, None, ds, torch.device("cpu"))]).numpy()


def test_slots_hold_each_frame_of_the_window_alone():
    d, hidden, ds = 16, 80, 4
    x = np.random.default_rng(0).normal(size=(30, d)).astype(np.float32)
    x *= np.sqrt(d) / np.linalg.norm(x, axis=1, keepdims=True)  # the recognizer's feature scale
    net = _net(d, hidden)
    integrator_init(net, 0.3, seed=1, layout="slots", ds=ds)
    h = _states(net, x, ds)
    r = net.lstm.weight_ih_l0[2 * hidden:2 * hidden + d].detach().numpy()  # frame -> slot 0 (gain x rotation)
    end = 20
    for k in range(ds):  # slot k of the window ending at `end` holds frame end - k, and only it
        slot = h[end, k * d:(k + 1) * d] @ r  # back through the rotation: ~ a positive multiple of x
        cos = [float(slot @ x[end - j] / (np.linalg.norm(slot) * np.linalg.norm(x[end - j]))) for j in range(ds)]
        assert cos[k] > 0.99, (k, cos)
        assert max(abs(c) for j, c in enumerate(cos) if j != k) < 0.6  # other frames: only chance overlap
    assert np.abs(h[end, ds * d:]).max() < 1e-6  # units beyond ds slots stay empty


def test_slots_fall_back_to_rotation_when_the_frames_do_not_fit():
    d, hidden = 16, 64
    a, b = _net(d, hidden), _net(d, hidden)
    integrator_init(a, 0.3, seed=1, layout="slots", ds=5)  # 5 x 16 > 64 units
    integrator_init(b, 0.3, seed=1, layout="rotation")
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    with pytest.raises(ValueError, match="layout"):
        integrator_init(a, 0.3, seed=1, layout="diagonal")


def _common_component_traversals(n: int = 120, d: int = 256, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Reference and query like uncentred CNN embeddings: a large shared mean direction (most of
    the norm) plus smooth place-specific parts; the query is the reference with new noise."""
    rng = np.random.default_rng(seed)
    mean = np.abs(rng.normal(size=d)) * 3.0
    walk = np.cumsum(rng.normal(size=(n, d)), axis=0) * 0.15
    ref = mean + walk + rng.normal(scale=0.5, size=(n, d))
    qry = mean + walk + rng.normal(scale=0.5, size=(n, d))
    return ref.astype(np.float32), qry.astype(np.float32)


def _window_cosines(rec, desc: np.ndarray) -> np.ndarray:
    h = np.concatenate([s.numpy() for _, s, _ in rec._states(desc, None)])
    return h / np.linalg.norm(h, axis=1, keepdims=True)


def test_the_default_window_state_is_the_frames_side_by_side_even_with_a_dominant_common_component():
    """The state's cosine of two windows is the mean cosine of their frames' features (the diagonal
    sum in the network's own units), so DeepSeqSLAM ranks places as the diagonal over the features it
    holds. At the reference gain the cell's tanh bent the common component (see gains.py)."""
    from loop_closure.deepseqslam import DeepSeqSLAM
    from loop_closure.deepseqslam.gains import REFERENCE_GAIN
    from loop_closure.deepseqslam.windows import window_indices

    ref, qry = _common_component_traversals()
    ds = 5
    errors = {}
    for gain in (None, REFERENCE_GAIN):
        rec = DeepSeqSLAM(ds=ds, hidden=512, whiten_power=0.0, **({} if gain is None else {"integrator_init": gain}))
        rec.fit(ref)
        fr, fq = rec._features(ref), rec._features(qry)
        ir, iq = window_indices(len(fr), ds, np.arange(len(fr))), window_indices(len(fq), ds, np.arange(len(fq)))
        want = np.einsum("mkd,nkd->mn", fq[iq], fr[ir]) / (ds * fr.shape[1])  # mean per-frame cosine
        got = _window_cosines(rec, qry) @ _window_cosines(rec, ref).T
        errors[gain] = float(np.abs(got - want).max())
        if gain is None:
            assert rec.settings.integrator_init < REFERENCE_GAIN
            np.testing.assert_array_equal(rec.match_topk(qry, None, k=1).idx[:, 0], want.argmax(axis=1))
    assert errors[None] < 2e-3, errors
    assert errors[REFERENCE_GAIN] > 5 * errors[None], errors  # what the linear start fixed


def test_the_imprinted_head_keeps_the_reference_gains_logits():
    """The head undoes the smaller gain: the logits (the softmax's sharpness) are the reference
    gain's without its tanh compression (not 30x smaller), a little larger: here 10-17 %."""
    from loop_closure.deepseqslam import DeepSeqSLAM
    from loop_closure.deepseqslam.gains import REFERENCE_GAIN

    ref, qry = _common_component_traversals(seed=1)
    ref, qry = ref - ref.mean(axis=0), qry - ref.mean(axis=0)
    tops = []
    for gain in (None, REFERENCE_GAIN):
        rec = DeepSeqSLAM(ds=3, hidden=256, **({} if gain is None else {"integrator_init": gain}))
        rec.fit(ref)
        with torch.no_grad():
            logits = torch.cat([rec.net.head(h) for _, h, _ in rec._states(qry, None)]).numpy()
        tops.append(logits.max(axis=1))
    ratio = tops[0] / tops[1]
    assert ratio.min() >= 1.0 and ratio.max() <= 1.25, (ratio.min(), ratio.max())


def test_the_reference_gain_stays_where_tanh_is_meant_or_gradient_epochs_follow():
    from loop_closure.deepseqslam import DeepSeqSLAM
    from loop_closure.deepseqslam.gains import LINEAR_GAIN, REFERENCE_GAIN

    assert DeepSeqSLAM(ds=3).settings.integrator_init == LINEAR_GAIN  # the imprinted matcher
    assert DeepSeqSLAM(ds=3, position_frame="relative").settings.integrator_init == LINEAR_GAIN
    assert DeepSeqSLAM(ds=3, position_frame="absolute").settings.integrator_init == REFERENCE_GAIN  # position steps
    assert DeepSeqSLAM(ds=3, epochs=5).settings.integrator_init == REFERENCE_GAIN  # Adam follows
    assert DeepSeqSLAM(ds=3, imprint=False).settings.integrator_init == REFERENCE_GAIN
    assert DeepSeqSLAM(ds=3, integrator_init=0.1).settings.integrator_init == 0.1  # stated: kept
