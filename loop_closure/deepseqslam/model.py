"""The DeepSeqSLAM network: [descriptor d_t, position p_t] -> one LSTM layer -> N-way place logits.

Chancán & Milford, "DeepSeqSLAM: A Trainable CNN+RNN for Joint Global Description and Sequence-based
Place Recognition" (NeurIPS 2020 ML4AD). The logits of the last step of a window of ``ds`` frames
name the reference place. torch is imported here only (this module is loaded when a DeepSeqSLAM
is built or trained, never by the CLI at start-up).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class ModelConfig:
    """Shape of the network (saved with every checkpoint).

    descriptor_dim: D; position_dim: 0 (no position input) or 2; hidden: LSTM units (paper 512);
    places: N, the number of reference places; input_dropout: dropout on the input features
    (training only; a season-robustness regulariser, 0 = the paper's network).
    """

    descriptor_dim: int
    position_dim: int
    hidden: int
    places: int
    input_dropout: float = 0.0

    def to_json(self) -> dict:
        return asdict(self)


class DeepSeqNet(nn.Module):
    """x: (B, T, D + P) float32 -> logits (B, N) of the last step."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.drop = nn.Dropout(cfg.input_dropout)
        self.lstm = nn.LSTM(cfg.descriptor_dim + cfg.position_dim, cfg.hidden, num_layers=1, batch_first=True)
        self.head = nn.Linear(cfg.hidden, cfg.places)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(self.drop(x))
        return self.head(out[:, -1])


def soft_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy against a target distribution (B, N) (one-hot gives the usual loss)."""
    return -(target * torch.log_softmax(logits, dim=1)).sum(dim=1).mean()


def _ifog(h: int) -> torch.Tensor:
    """Row order that puts the three sigmoid gates first: PyTorch's (i, f, g, o) -> (i, f, o, g)."""
    return torch.cat([torch.arange(0, 2 * h), torch.arange(3 * h, 4 * h), torch.arange(2 * h, 3 * h)])


@torch.no_grad()
def input_projection(net: DeepSeqNet, frame_feats: torch.Tensor) -> torch.Tensor:
    """W_ih d + b of every frame, gates in ``window_states``' order: (M, D) -> (M, 4H)."""
    lstm, d = net.lstm, net.cfg.descriptor_dim
    perm = _ifog(net.cfg.hidden).to(frame_feats.device)
    bias = (lstm.bias_ih_l0 + lstm.bias_hh_l0)[perm]
    return torch.addmm(bias, frame_feats, lstm.weight_ih_l0[perm, :d].t())


@torch.no_grad()
def window_states(net: DeepSeqNet, xp: torch.Tensor, idx: torch.Tensor,
                  window_pos: torch.Tensor | None = None) -> torch.Tensor:
    """Last hidden state (B, H) of every window, the same numbers as ``net.lstm`` (inference only).

    xp: (M, 4H) ``input_projection`` of the traversal's frames; idx: (B, T) int64 frame indices
    of each window; window_pos: (B, T, P) position features of each window or None.
    Why not ``nn.LSTM``: sliding windows share frames, so the input projection W_ih d is computed
    once per frame (M rows) instead of once per window step (B x T rows), the first step skips
    the recurrent product (h_0 = 0), and a window can be scored alone (``DeepSeqSLAM.query``).
    Measured: the LSTM part takes 1.45x less CPU time than ``nn.LSTM`` (4000 windows, ds 10, one
    thread); a whole 35,768 x 35,768 match is only 1.03x faster, the classifier dominates
    (benchmarks/matching_scale.py, ``speedup_vs_nn_lstm``)."""
    h_dim, d = net.cfg.hidden, net.cfg.descriptor_dim
    perm = _ifog(h_dim).to(xp.device)
    w_hh_t = net.lstm.weight_hh_l0[perm].t()
    w_pos = net.lstm.weight_ih_l0[perm, d:].t() if window_pos is not None else None
    h = c = None
    for t in range(idx.shape[1]):
        gates = xp[idx[:, t]]
        if w_pos is not None:
            gates.addmm_(window_pos[:, t], w_pos)
        if h is not None:
            gates.addmm_(h, w_hh_t)
        gates[:, :3 * h_dim].sigmoid_()
        i, f, o, g = gates.chunk(4, dim=1)
        g.tanh_()
        if c is None:
            c = i * g
        else:
            c.mul_(f).addcmul_(i, g)
        h = o.mul_(torch.tanh(c))
    return h


@torch.no_grad()
def head_topk(net: DeepSeqNet, h: torch.Tensor, k: int,
              extra_logits: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Top-k places of hidden states h (B, H) -> (indices (B, k) int64, softmax probabilities
    (B, k) float32); extra_logits (B, N) are added before the softmax (e.g. the motion term).
    (torch's fused softmax is faster here than logsumexp + exp of the top-k.)"""
    logits = torch.addmm(net.head.bias, h, net.head.weight.t())  # (B, N)
    if extra_logits is not None:
        logits += extra_logits
    prob = torch.softmax(logits, dim=1)
    k = min(k, prob.shape[1])
    # max is several times cheaper than topk on 35,768-wide rows
    top, idx = prob.max(dim=1, keepdim=True) if k == 1 else prob.topk(k, dim=1)
    return idx, top

