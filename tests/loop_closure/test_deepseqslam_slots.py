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
