"""What a fitted DeepSeqSLAM keeps beside its network for inference: the LSTM weights prepared
once, the live query's streaming window state, and the place index over its last layer.

Streaming (``WindowStream``): the window ending at frame k starts from h = 0 at frame k - ds + 1,
so its state cannot be continued from the window before it, but it shares its frames with the
ds - 1 windows still in flight. Each frame advances all in-flight windows by one step in a single
(ds - 1, H) x (H, 4H) product and starts a new one; the oldest completes. One window's worth of
arithmetic per frame, the recurrent weights read once instead of ds - 1 times (H = 2048, 1
thread: 9 vector products ~27 ms, one 9-row product ~13 ms), the same numbers as
``model.window_states`` to float32 rounding. It holds only while every frame's input is the same
in every window that contains it: descriptors alone or absolute positions. Relative positions are
re-expressed per window (``windows.relative_to_window``), so there each query recomputes its
window (``DeepSeqSLAM._states``).

The place index (``head_search``): logits = W h + b is a maximum-inner-product search over the
rows of [W, b] (``loop_closure.search``). Its confidence is the softmax over the retrieved
``candidates`` places, p^_1 = exp(l_1) / sum_{j in K} exp(l_j): never below the exact softmax
p_1 (the denominator leaves the other places out), and when the K retrieved are the true top K,
p_1 >= p^_1 S_K / (S_K + (N - K) exp(l_K)), S_K = sum_{j in K} exp(l_j): equal wherever the
logits beyond the K-th are far below the best (the imprinted head's are: a cosine x 30).
They are not when every place is alike to the query: uncentred CNN embeddings projected, not
whitened, put a common component in every window's cosine (Nordland MobileNet, ds 10: AUC 0.349
from the candidates alone against 0.316 exact). So the denominator also gets the places beyond the
candidates, estimated: a fixed uniform sample R of ``tail_sample`` places is scored exactly per
query (|R| x H, next to the search's own work), and (N - K) x the mean of exp(l_j) over the sampled
places not retrieved stands for the rest, an unbiased estimate of their sum. The confidence is then
no longer a bound but an estimate of p_1 (tested within a few per cent on flat logits).
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np
import torch

from loop_closure.deepseqslam.model import DeepSeqNet, PreparedLSTM, head_topk, lstm_cell, prepare_lstm, recurrent_addmm
from loop_closure.search import InnerProductIndex, SearchConfig

log = logging.getLogger(__name__)


def _weights_key(params) -> tuple:
    """Changes whenever a parameter is replaced or modified in place (optimizer step, copy_,
    load_state_dict): torch counts in-place writes per tensor in ``_version``."""
    return tuple((p.data_ptr(), p._version) for p in params)


class WindowStream:
    """The windows in flight over a live query traversal (module doc).

    ``state(raw, project)``: raw (ds, R) the window's raw inputs, oldest first (descriptors, and
    positions where they are an input); project(rows (n, R)) -> (n, 4H) gate pre-activations of
    those frames. Returns the last hidden state (1, H) of the window. When raw[:-1] is the
    previous window's raw[1:] (the traversal moved one frame on), one step; otherwise the window's
    frames are replayed (``primed``), which also starts the windows that the next frames finish.
    """

    def __init__(self, prep: PreparedLSTM, ds: int) -> None:
        self.prep, self.ds = prep, ds
        self._raw: np.ndarray | None = None  # (ds - 1, R) the last frames, what the next window must start with
        self._h = self._c = None  # (W, H) in-flight windows, oldest first; None: none
        self.primed = self.advanced = 0

    @torch.no_grad()
    def state(self, raw: np.ndarray, project: Callable[[np.ndarray], torch.Tensor]) -> torch.Tensor:
        raw = np.asarray(raw)
        if len(raw) != self.ds:
            raise ValueError(f"a window of {self.ds} frames is streamed, got {len(raw)}")
        if self._raw is not None and self._raw.shape[1:] == raw.shape[1:] and np.array_equal(raw[:-1], self._raw):
            out = self._advance(project(raw[-1:])[0])
            self.advanced += 1
        else:
            self._h = self._c = None
            xp = project(raw)
            for t in range(self.ds):
                out = self._advance(xp[t])
            self.primed += 1
        self._raw = raw[1:].copy()
        return out

    def _advance(self, x: torch.Tensor) -> torch.Tensor | None:
        """One frame: x (4H,) its gate pre-activations. Every in-flight window takes one step, a new
        one starts; returns the state (1, H) of the window that completes (None while priming)."""
        h_new, c_new = lstm_cell(x[None].clone(), None)  # h_0 = 0: no recurrent product
        if self._h is None:
            h, c = h_new, c_new
        else:
            gates = recurrent_addmm(x, self._h, self.prep)
            h, c = lstm_cell(gates, self._c)
            h, c = torch.cat([h, h_new]), torch.cat([c, c_new])
        done = len(h) == self.ds
        self._h, self._c = (h[1:], c[1:]) if done else (h, c)
        if len(self._h) == 0:
            self._h = self._c = None
        return h[:1] if done else None


class InferenceCache:
    """Prepared LSTM weights, the live stream and the head's place index of one network, each
    rebuilt when the weights it was made from change (so fit, load, training or editing a
    parameter in place never leave a stale copy)."""

    def __init__(self, net: DeepSeqNet) -> None:
        self.net = net
        self._prep: PreparedLSTM | None = None
        self._prep_key = None
        self._stream: WindowStream | None = None
        self._index: InnerProductIndex | None = None
        self._index_key = None
        self._tail = None  # (place ids (m,), W (m, H), b (m,)) of the tail sample
        self._tail_key = None

    def lstm(self) -> PreparedLSTM:
        key = _weights_key(self.net.lstm.parameters())
        if self._prep is None or key != self._prep_key:
            self._prep, self._prep_key = prepare_lstm(self.net), key
        return self._prep

    def stream(self, ds: int) -> WindowStream:
        prep = self.lstm()
        if self._stream is None or self._stream.prep is not prep or self._stream.ds != ds:
            self._stream = WindowStream(prep, ds)
        return self._stream

    def head_index(self, cfg: SearchConfig) -> InnerProductIndex:
        """The index over [W, b] (built on first use)."""
        key = (_weights_key(self.net.head.parameters()), cfg)
        if self._index is None or key != self._index_key:
            head = self.net.head
            # views on the network's memory, not copies (1M places x 512 units is 2 GB)
            w = head.weight.detach().cpu().numpy()
            b = head.bias.detach().cpu().numpy()
            self._index, self._index_key = InnerProductIndex(w, b, cfg), key
        return self._index

    def tail_sample(self, cfg: SearchConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(place ids (m,), their head rows (m, H), biases (m,)): a fixed uniform sample of the
        places (seeded by ``cfg.seed``), copied once per set of head weights; None when off."""
        n = self.net.cfg.places
        m = min(cfg.tail_sample, n)
        if m <= 0:
            return None
        key = (_weights_key(self.net.head.parameters()), m, cfg.seed)
        if self._tail is None or key != self._tail_key:
            ids = np.sort(np.random.default_rng([cfg.seed, 7]).choice(n, m, replace=False))
            w = self.net.head.weight.detach().cpu().numpy()[ids]
            b = self.net.head.bias.detach().cpu().numpy()[ids]
            self._tail, self._tail_key = (ids, np.ascontiguousarray(w), b), key
        return self._tail


def softmax_with_tail(logits: np.ndarray, idx: np.ndarray, h: np.ndarray, places: int, tail) -> np.ndarray:
    """Probabilities (B, K) of the K retrieved places (logits (B, K) sorted, ids idx (B, K)) with
    the softmax's denominator over all ``places``: the retrieved ones exactly, the others
    estimated from the tail sample (``InferenceCache.tail_sample``; module doc). h: (B, H) states."""
    if tail is None or logits.shape[1] >= places:
        return softmax_topk(logits)
    ids, w, b = tail
    e = _shifted_exp(logits)
    lr = (h.astype(np.float32) @ w.T + b).astype(np.float64) - logits[:, :1]  # (B, m)
    # sampled places that were retrieved are already in the candidates' sum (ids are sorted)
    pos = np.minimum(np.searchsorted(ids, idx), len(ids) - 1)
    hit = ids[pos] == idx
    fresh = np.ones(lr.shape, bool)
    fresh[np.nonzero(hit)[0], pos[hit]] = False
    out = np.exp(lr, out=np.zeros_like(lr), where=fresh)
    count = fresh.sum(axis=1)
    tail_sum = np.where(count > 0, out.sum(axis=1) / np.maximum(count, 1) * (places - logits.shape[1]), 0.0)
    return (e / (e.sum(axis=1) + tail_sum)[:, None]).astype(np.float32)


def softmax_topk(logits: np.ndarray) -> np.ndarray:
    """Softmax over each row's retrieved logits (B, K), float32 (the module doc's p^)."""
    e = _shifted_exp(logits)
    return (e / e.sum(axis=1, keepdims=True)).astype(np.float32)


def _shifted_exp(logits: np.ndarray) -> np.ndarray:
    """exp(l - l_1) of each row's retrieved logits (B, K), float64; 0 where a logit is -inf."""
    z = logits.astype(np.float64) - logits[:, :1]
    return np.exp(z, where=np.isfinite(z), out=np.zeros_like(z))


@torch.no_grad()
def head_search(net: DeepSeqNet, h: torch.Tensor, k: int, motion: torch.Tensor | None, cfg: SearchConfig,
                cache: InferenceCache) -> tuple[np.ndarray, np.ndarray]:
    """Top-k places of hidden states h (B, H) -> (idx (B, k) int64, probabilities (B, k) float32):
    exact (``model.head_topk``, softmax over all N) or by the FAISS index (the softmax over the
    ``candidates`` retrieved and the estimated tail, ``softmax_with_tail``). With the motion term
    (B, N) (odometry positions) the search stays exact: it is not folded into the index (with
    ``auto`` sigma it scales per query)."""
    if cfg.resolve(net.cfg.places) == "exact" or motion is not None:
        if motion is not None and cfg.mode == "faiss":
            log.debug("motion term: exact place search")
        i, p = head_topk(net, h, k, motion)
        return i.cpu().numpy(), p.cpu().numpy()
    kk = min(max(k, cfg.candidates), net.cfg.places)
    hn = h.cpu().numpy()
    idx, logits = cache.head_index(cfg).search(hn, kk)
    return idx[:, :k], softmax_with_tail(logits, idx, hn, net.cfg.places, cache.tail_sample(cfg))[:, :k]
