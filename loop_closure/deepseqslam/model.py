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


def _gate_rows(net: DeepSeqNet, w: torch.Tensor) -> torch.Tensor:
    """Rows of an LSTM weight (or bias) in ``window_states``' order (i, f, o, g), the g rows
    doubled: tanh(x) = 2 sigmoid(2x) - 1, so one sigmoid over all four gates replaces the
    sigmoid + tanh pair (measured: 4.7 ms against 6.1 ms per step of 1024 windows, H = 512)."""
    h = net.cfg.hidden
    out = w[_ifog(h).to(w.device)]
    out[3 * h:] *= 2.0
    return out


@dataclass(frozen=True)
class PreparedLSTM:
    """The LSTM's weights in ``window_states``' layout, made once per set of weights: the row
    gather of ``_gate_rows`` copies the whole (4H, H) recurrent matrix (64 MB at H = 2048, ~16 ms),
    which per live query cost more than the window's arithmetic.

    w_in_t: (D, 4H) descriptor input weights, transposed, contiguous; w_pos_t: (P, 4H) or None
    (no position input); w_hh_t: (H, 4H) recurrent weights, transposed, contiguous; bias: (4H,)
    the two PyTorch biases summed. All float32 on the network's device. hh_gather: when every
    gate column of w_hh_t has at most one non-zero (an imprinted network's recurrence is a shift
    of the state by one frame's units, ``train.integrator_init`` "slots"), (cols, rows, values)
    of those entries, and the recurrent product is a gather (``recurrent_addmm``); else None."""

    w_in_t: torch.Tensor
    w_pos_t: torch.Tensor | None
    w_hh_t: torch.Tensor
    bias: torch.Tensor
    hh_gather: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None


def _column_gather(w_t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """(cols, rows, values) of a (H, G) matrix with at most one non-zero per column, else None."""
    nz = w_t != 0
    if bool((nz.sum(dim=0) > 1).any()):
        return None
    rows, cols = torch.nonzero(nz, as_tuple=True)
    return cols.contiguous(), rows.contiguous(), w_t[rows, cols].contiguous()


def recurrent_addmm(base: torch.Tensor, h: torch.Tensor, prep: PreparedLSTM, inplace: bool = False) -> torch.Tensor:
    """base + h @ w_hh_t, (B, 4H): a new tensor, or ``base`` (B, 4H) itself updated (``inplace``). With ``hh_gather`` the product is a gather of h's
    units: O(B H) instead of O(B H 4H) (H = 2048: 9 rows in ~0.05 ms instead of ~13 ms). Exact
    wherever the non-zeros are powers of two (the shift's 1, doubled in the g rows: products and
    the one sum per entry round the same as the GEMM's), else within float32 rounding."""
    if prep.hh_gather is None:
        return base.addmm_(h, prep.w_hh_t) if inplace else torch.addmm(base, h, prep.w_hh_t)
    cols, rows, vals = prep.hh_gather
    if inplace:
        out = base
    else:
        out = base.expand(len(h), -1).clone() if base.dim() == 1 or len(base) != len(h) else base.clone()
    out[:, cols] += h[:, rows] * vals
    return out


@torch.no_grad()
def prepare_lstm(net: DeepSeqNet) -> PreparedLSTM:
    lstm, d = net.lstm, net.cfg.descriptor_dim
    w_pos = _gate_rows(net, lstm.weight_ih_l0[:, d:]).t().contiguous() if net.cfg.position_dim else None
    w_hh_t = _gate_rows(net, lstm.weight_hh_l0).t().contiguous()
    return PreparedLSTM(_gate_rows(net, lstm.weight_ih_l0[:, :d]).t().contiguous(), w_pos, w_hh_t,
                        _gate_rows(net, lstm.bias_ih_l0 + lstm.bias_hh_l0).contiguous(), _column_gather(w_hh_t))


@torch.no_grad()
def input_projection(net: DeepSeqNet, frame_feats: torch.Tensor, prep: PreparedLSTM | None = None) -> torch.Tensor:
    """W_ih d + b of every frame, gates in ``window_states``' order: (M, D) -> (M, 4H)."""
    prep = prepare_lstm(net) if prep is None else prep
    return torch.addmm(prep.bias, frame_feats, prep.w_in_t)


def lstm_cell(gates: torch.Tensor, c: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """One LSTM step from the gate pre-activations (B, 4H) in ``window_states``' order (overwritten)
    and the cell state (B, H) (None: the window's first step, c_0 = 0; updated in place) ->
    (h, c), both (B, H)."""
    gates.sigmoid_()
    i, f, o, g = gates.chunk(4, dim=1)  # g holds sigmoid(2x): tanh(x) = 2 g - 1
    if c is None:
        c = i * g.mul_(2.0).sub_(1.0)
    else:
        c.mul_(f).addcmul_(i, g, value=2.0).sub_(i)  # c f + i (2 g - 1)
    s = torch.sigmoid(c * 2.0)
    return s.mul_(o).mul_(2.0).sub_(o), c  # o tanh(c)


@torch.no_grad()
def window_states(net: DeepSeqNet, xp: torch.Tensor, idx: torch.Tensor,
                  window_pos: torch.Tensor | None = None, prep: PreparedLSTM | None = None) -> torch.Tensor:
    """Last hidden state (B, H) of every window, the same numbers as ``net.lstm`` (inference only).

    xp: (M, 4H) ``input_projection`` of the traversal's frames; idx: (B, T) int64 frame indices
    of each window; window_pos: (B, T, P) position features of each window or None; prep: the
    network's ``prepare_lstm`` (made here when None).
    Why not ``nn.LSTM``: sliding windows share frames, so the input projection W_ih d is computed
    once per frame (M rows) instead of once per window step (B x T rows), the first step skips
    the recurrent product (h_0 = 0), and a window can be scored alone (``DeepSeqSLAM.query``).
    Measured with ``head_topk``: a whole match is 1.2x faster than ``nn.LSTM`` + ``nn.Linear`` +
    softmax on the same windows (benchmarks/matching_scale.py, ``speedup_vs_nn_lstm``; the
    classifier dominates at 35,768 places)."""
    prep = prepare_lstm(net) if prep is None else prep
    w_pos = prep.w_pos_t if window_pos is not None else None
    h = c = None
    b = idx.shape[0]
    # windows ending at consecutive frames (the usual case) read consecutive rows of xp at every
    # step: then the GEMM reads them in place instead of after a gather copy
    runs = b == 1 or bool(torch.all(idx[1:] - idx[:-1] == 1))
    for t in range(idx.shape[1]):
        if runs:
            first = int(idx[0, t])
            rows = xp[first:first + b]
            gates = rows.clone() if h is None else recurrent_addmm(rows, h, prep)
        else:
            gates = xp[idx[:, t]]  # a gathered copy: updated in place
            if h is not None:
                recurrent_addmm(gates, h, prep, inplace=True)
        if w_pos is not None:
            gates.addmm_(window_pos[:, t], w_pos)
        h, c = lstm_cell(gates, c)
    return h


def _row_max(x: torch.Tensor, group: int = 64) -> tuple[torch.Tensor, torch.Tensor]:
    """(max, argmax) of each row, both (B, 1). torch's max with indices runs ~9x slower than amax
    on wide rows here, so: amax over groups of ``group`` columns, argmax of those, then the
    argmax inside the winning group (measured 0.55 ms against 1.16 ms for 1024 x 2048)."""
    b, n = x.shape
    if n % group or n < 2 * group:
        return x.max(dim=1, keepdim=True)
    gi = x.view(b, n // group, group).amax(dim=2).argmax(dim=1, keepdim=True)
    cols = gi * group + torch.arange(group, device=x.device)
    m, j = x.gather(1, cols).max(dim=1, keepdim=True)
    return m, cols.gather(1, j)


@torch.no_grad()
def head_topk(net: DeepSeqNet, h: torch.Tensor, k: int, extra_logits: torch.Tensor | None = None,
              chunk: int = 2048) -> tuple[torch.Tensor, torch.Tensor]:
    """Top-k places of hidden states h (B, H) -> (indices (B, k) int64, softmax probabilities
    (B, k) float32); extra_logits (B, N) are added before the softmax (e.g. the motion term).

    Why by hand: the softmax is streamed over ``chunk`` places at a time (the running max and sum
    of exponentials of "online softmax", Milakov & Gimelshein 2018), so the (B, N) logits are
    never written out and read back three times; each chunk's logits stay in cache. Measured on
    a 1024 x 35,768 block (2 cores): 0.52 s against 0.60 s for addmm + torch.softmax + max, the
    GEMM alone being ~0.46 s; the same probabilities to float32 rounding."""
    w, bias = net.head.weight, net.head.bias
    n = w.shape[0]
    k = min(k, n)
    with_bias = bool(bias.any())
    run_max = run_sum = top_l = top_i = None
    for c0 in range(0, n, chunk):
        c1 = min(n, c0 + chunk)
        wc = w[c0:c1].t()
        logits = torch.addmm(bias[c0:c1], h, wc) if with_bias else torch.mm(h, wc)
        if extra_logits is not None:
            logits += extra_logits[:, c0:c1]
        cl, ci = _row_max(logits) if k == 1 else logits.topk(min(k, c1 - c0), dim=1)
        ci = ci + c0
        # a chunk that is all -inf (e.g. an extra term excluding places) must add 0, not NaN
        m = cl[:, :1].clamp_min(torch.finfo(cl.dtype).min)
        s = logits.sub_(m).exp_().sum(dim=1, keepdim=True)
        if run_max is None:
            run_max, run_sum, top_l, top_i = m, s, cl, ci
            continue
        new_max = torch.maximum(run_max, m)
        run_sum = run_sum * torch.exp(run_max - new_max) + s * torch.exp(m - new_max)
        run_max = new_max
        top_l, pos = torch.cat([top_l, cl], dim=1).topk(min(k, top_l.shape[1] + cl.shape[1]), dim=1)
        top_i = torch.cat([top_i, ci], dim=1).gather(1, pos)
    return top_i, torch.exp(top_l - run_max) / run_sum
