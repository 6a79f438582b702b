"""Training loop of DeepSeqSLAM: Adam, soft cross-entropy, checkpoints every epoch, resumable,
seeded, optionally DistributedDataParallel (launched by torchrun: gloo on CPU, nccl on GPU).

Every epoch visits each reference place once as the last frame of a window (split across ranks
under DDP). Generalisation aids (all optional, see ``TrainConfig``): per-frame choice among
augmented descriptor copies, variable-stride windows, Gaussian soft targets over neighbouring
places, feature noise, input dropout, weight decay, position noise.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from loop_closure.deepseqslam.gains import REFERENCE_GAIN
from loop_closure.deepseqslam.model import DeepSeqNet, ModelConfig, soft_cross_entropy
from loop_closure.deepseqslam.windows import PositionNormalizer, jittered_windows

log = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    """Hyper-parameters. ``label_sigma`` is in places (0 = one-hot); ``feature_noise`` is the std of
    Gaussian noise added to the (unit-variance) descriptor features; ``window_jitter`` the max extra
    stride per window step; ``position_noise_m`` noise on absolute positions in metres,
    ``position_scale_jitter`` a random per-window scale (1 +- x) of relative (odometry) motion;
    ``position_gain`` (tanh units per km, absolute positions only; 0 = off): see ``position_ridges``."""

    epochs: int = 30
    lr: float = 1e-3
    batch_size: int = 64
    weight_decay: float = 0.0
    seed: int = 0
    device: str = "cpu"
    label_sigma: float = 0.0
    label_radius: int = 0
    feature_noise: float = 0.0
    window_jitter: int = 0
    position_noise_m: float = 0.0
    position_scale_jitter: float = 0.0
    forget_bias: float = 0.0
    integrator_init: float = 0.0
    integrator_layout: str = "rotation"  # rotation | slots (see integrator_init)
    position_gain: float = 0.0
    imprint: bool = False
    imprint_scale: float = 30.0
    checkpoint_dir: str | None = None
    resume: bool = False
    keep_checkpoints: int = 3  # newest epoch_NNN.pt files kept (plus last.pt); each is ~N x 2 MB

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class TrainResult:
    epochs: int  # the epoch count reached (continues across resumes)
    loss: float
    train_accuracy: float  # top-1 on the clean reference windows, exact place
    seconds: float
    history: list[float] = field(default_factory=list)


def _distributed() -> tuple[int, int]:
    """(rank, world size); initialises the process group when launched by torchrun."""
    if "WORLD_SIZE" not in os.environ or int(os.environ["WORLD_SIZE"]) <= 1:
        return 0, 1
    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() and os.environ.get("SLAM_DDP_BACKEND") != "gloo" else "gloo"
        dist.init_process_group(backend=backend)
    return dist.get_rank(), dist.get_world_size()


def soft_targets(end: np.ndarray, n: int, sigma: float, radius: int) -> np.ndarray:
    """(B, N) float32 target distributions: Gaussian over places end-radius..end+radius."""
    t = np.zeros((len(end), n), np.float32)
    if sigma <= 0 or radius <= 0:
        t[np.arange(len(end)), end] = 1.0
        return t
    off = np.arange(-radius, radius + 1)
    w = np.exp(-0.5 * (off / sigma) ** 2).astype(np.float32)
    cols = end[:, None] + off[None, :]
    ok = (cols >= 0) & (cols < n)
    rows = np.broadcast_to(np.arange(len(end))[:, None], cols.shape)
    t[rows[ok], cols[ok]] = np.broadcast_to(w, cols.shape)[ok]
    return t / t.sum(axis=1, keepdims=True)


def build_inputs(bank: np.ndarray, idx: np.ndarray, aug: np.ndarray | None = None,
                 window_positions: np.ndarray | None = None, norm: PositionNormalizer | None = None) -> np.ndarray:
    """Network input (B, T, D [+2]) for windows idx (B, T); aug (B, T) picks a copy of the bank
    (A, N, D); window_positions (B, T, 2) raw metres, turned into features by ``norm``."""
    x = bank[0 if aug is None else aug, idx]
    if window_positions is None or norm is None:
        return np.array(x, dtype=np.float32)
    return np.concatenate([x, norm(window_positions)], axis=2).astype(np.float32)


INTEGRATOR_LAYOUTS = ("rotation", "slots")


def integrator_init(net: DeepSeqNet, gain: float, seed: int, layout: str = "rotation", ds: int = 1) -> None:
    """Start the LSTM as a near-linear sequence embedder: input/output gates open (bias +6), forget
    gate closed (bias -6), cell input g = tanh(gain * U x_t + Q h_{t-1}). Then h_T ~ sum_k Q^k U
    x_{T-k}: each frame of the window lands in its own copy of the input space, so <h_query, h_ref>
    ~ sum of per-frame similarities (SeqSLAM's diagonal sum) rather than the similarity of summed
    frames (measured on Nordland summer->winter, 1200 places, ds = 10: AUC 0.44 vs 0.12).

    layout "rotation": U orthonormal columns, Q a random rotation. The copies are only nearly
    orthogonal: <Q^k U x, Q^l U x'> adds cross terms of relative size ~ 1/sqrt(H) per frame pair,
    ds (ds - 1) of them per window, and with ds x d_in > H the copies must overlap.
    layout "slots": U a random rotation into units 0 .. d_in - 1 and Q a shift by d_in units (a
    permutation), so frame T-k sits in units [k d_in, (k + 1) d_in) alone and <h_q, h_r> is the
    diagonal sum without cross terms: the window's state is the ds frames side by side. It needs
    ds x d_in <= H (otherwise: the rotation layout, logged). The gain is scaled by sqrt(d_in / H),
    the per-unit size a frame has in the rotation layout, which keeps tanh near linear: at the
    full gain 0.3 the oldest frame of a ds = 10 window came out at 0.6 x the newest's norm (two
    tanh per step) and the window scores drifted from the diagonal sum (town seed 1 day -> rain,
    MobileNet, 51 dims a frame: recall@1 0.13 vs 0.29 for the exact diagonal sum; 0.1: 0.26). The
    imprinted recognizer now starts at ``gains.LINEAR_GAIN`` (0.01), where the state is the frames
    side by side within float32 (``gains``)."""
    if layout not in INTEGRATOR_LAYOUTS:
        raise ValueError(f"integrator layout must be one of {INTEGRATOR_LAYOUTS}, got {layout!r}")
    h = net.cfg.hidden
    w_ih, w_hh = net.lstm.weight_ih_l0, net.lstm.weight_hh_l0
    d_in = w_ih.shape[1]
    g = torch.Generator().manual_seed(seed)
    if layout == "slots" and ds * d_in > h:
        log.info("integrator slots need ds x inputs = %d x %d <= %d units: rotation layout instead", ds, d_in, h)
        layout = "rotation"
    if layout == "slots":
        r, _ = torch.linalg.qr(torch.randn(d_in, d_in, generator=g))
        u = torch.zeros(h, d_in)
        u[:d_in] = r * float(np.sqrt(d_in / h))
        q = torch.zeros(h, h)
        units = torch.arange(h)
        q[(units + d_in) % h, units] = 1.0  # unit i -> unit i + d_in: one slot older per step
    else:
        u, _ = torch.linalg.qr(torch.randn(max(h, d_in), min(h, d_in), generator=g))
        u = (u if h >= d_in else u.T)[:h, :d_in]
        q, _ = torch.linalg.qr(torch.randn(h, h, generator=g))
    with torch.no_grad():
        for t in (w_ih, w_hh, net.lstm.bias_ih_l0, net.lstm.bias_hh_l0):
            t.zero_()
        w_ih[2 * h:3 * h] = (gain * u).to(w_ih.device)
        w_hh[2 * h:3 * h] = q.to(w_hh.device)
        for b in (net.lstm.bias_ih_l0, net.lstm.bias_hh_l0):
            b[:h], b[h:2 * h], b[3 * h:] = 3.0, -3.0, 3.0


def position_ridges(net: DeepSeqNet, positions: np.ndarray, norm: PositionNormalizer, gain_per_km: float,
                    seed: int) -> None:
    """Make every LSTM unit's cell input a soft step of the absolute position across the route:
    tanh(... + gain * a_i . (p - c_i)), a_i a random unit direction, c_i a random reference
    position, gain in tanh units per km (set in metres, so independent of ``position_scale``).
    Why: with the default init the position weights (~1/sqrt(H)) and biases (~1/sqrt(H)) put all
    step edges within ~1/scale of the route's bounding-box centre: at x1000 every unit only tells
    the quadrant, at x1 the whole route is in tanh's linear range; Adam needs ~1e4 steps to move
    them. Edges through route points tile the route instead (resolution ~ route length / H), so an
    imprinted head names places by position at once. positions: (N, 2) reference metres."""
    if norm.frame != "absolute" or norm.lo is None or norm.hi is None:
        raise ValueError("position_ridges needs a fitted absolute PositionNormalizer")
    h, d_pos = net.cfg.hidden, net.cfg.position_dim
    rng = np.random.default_rng([seed, 11])
    ang = rng.uniform(0.0, 2.0 * np.pi, h)
    a = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (H, 2) directions in metres
    c = np.asarray(positions, np.float64)[rng.integers(0, len(positions), h)]  # (H, 2) edge points
    span = np.maximum(norm.hi - norm.lo, 1e-9)
    # Feature f = (2 (p - lo) / span - 1) * scale  =>  dp/df = span / (2 scale) per axis.
    w = gain_per_km / 1000.0 * a * (span / (2.0 * norm.scale))[None, :]  # (H, 2) on features
    b = -(w * norm(c[:, None, :])[:, 0, :].astype(np.float64)).sum(axis=1)
    w_ih, bias = net.lstm.weight_ih_l0, net.lstm.bias_ih_l0
    with torch.no_grad():
        w_ih[2 * h:3 * h, w_ih.shape[1] - d_pos:] = torch.as_tensor(w, dtype=w_ih.dtype)
        bias[2 * h:3 * h] += torch.as_tensor(b, dtype=bias.dtype)


def set_forget_bias(net: DeepSeqNet, value: float) -> None:
    """Forget-gate bias (PyTorch gate order i, f, g, o; split over both bias vectors): a high value
    makes the cell sum its inputs over the whole window instead of forgetting them in ~2 steps."""
    h = net.cfg.hidden
    with torch.no_grad():
        for b in (net.lstm.bias_ih_l0, net.lstm.bias_hh_l0):
            b[h:2 * h] = value / 2.0


@torch.no_grad()
def imprint(net: DeepSeqNet, bank: np.ndarray, positions: np.ndarray | None, norm: PositionNormalizer | None,
            ds: int, dev: torch.device, scale: float) -> torch.Tensor:
    """Weight imprinting (Qi, Brown & Lowe, CVPR 2018): row j of the classifier = the normalised
    hidden state of reference window j (averaged over the bank's copies), bias 0. The network then
    starts as a nearest-template matcher over window embeddings, which generalises across
    conditions far better than a classifier fitted to one example per place; training refines it.
    Returns the clean copy's window states (N, H) (``train_accuracy`` of an untrained imprint)."""
    from loop_closure.deepseqslam.model import prepare_lstm

    n = bank.shape[1]
    acc = torch.zeros(n, net.cfg.hidden, device=dev)
    clean = torch.empty(n, net.cfg.hidden, device=dev)
    prep = prepare_lstm(net)  # the weights are the same for every copy (2048 units: 0.25 s a preparation)
    for copy in range(bank.shape[0]):
        for a, _, h in window_state_blocks(net, bank[copy], positions, norm, ds, dev, prep=prep):
            acc[a:a + len(h)] += torch.nn.functional.normalize(h, dim=1)
            if copy == 0:
                clean[a:a + len(h)] = h
    w = torch.nn.functional.normalize(acc, dim=1)
    net.head.weight.copy_(w * scale)
    net.head.bias.zero_()
    return clean


def _atomic_save(obj: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train(bank: np.ndarray, positions: np.ndarray | None, norm: PositionNormalizer | None, ds: int,
          mcfg: ModelConfig, cfg: TrainConfig) -> tuple[DeepSeqNet, TrainResult]:
    """Train on one reference traversal.

    bank: (A, N, D) float32 descriptors of the N reference places (copy 0 = the real images, others
      augmented); positions: (N, 2) metres or None; norm: fitted PositionNormalizer or None.
    """
    rank, world = _distributed()
    dev = torch.device(cfg.device)
    if dev.type == "cuda" and world > 1:
        dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    a, n, _ = bank.shape
    torch.manual_seed(cfg.seed)
    net = DeepSeqNet(mcfg).to(dev)
    if cfg.integrator_init > 0:
        integrator_init(net, cfg.integrator_init, cfg.seed, cfg.integrator_layout, ds)
    if cfg.forget_bias:
        set_forget_bias(net, cfg.forget_bias)
    if cfg.position_gain > 0 and positions is not None and norm is not None and norm.frame == "absolute":
        position_ridges(net, positions, norm, cfg.position_gain, cfg.seed)
    # made when there is an epoch to run: an imprinted fit (0 epochs) needs none, and the first
    # optimizer of a process imports torch._dynamo (~3 s of a cold `slam run` here)
    make_opt = lambda: torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)  # noqa: E731
    opt, start, history = None, 0, []
    ckdir = Path(cfg.checkpoint_dir) if cfg.checkpoint_dir else None
    if ckdir is not None and cfg.resume and (ckdir / "last.pt").exists():
        ck = torch.load(ckdir / "last.pt", map_location=dev, weights_only=False)
        if ck["model_config"] != mcfg.to_json():
            raise ValueError(f"{ckdir / 'last.pt'}: checkpoint is for a different network {ck['model_config']}")
        net.load_state_dict(ck["model"])
        opt = make_opt()
        opt.load_state_dict(ck["optimizer"])
        start, history = int(ck["epoch"]), list(ck["history"])
        log.info("resumed from %s at epoch %d", ckdir / "last.pt", start)
    clean = None
    if cfg.imprint and start == 0:
        # imprint_scale is stated for the reference gain: in the linear start the states scale with
        # the gain, and the head undoes it (gains.py)
        undo = REFERENCE_GAIN / cfg.integrator_init if cfg.integrator_init > 0 else 1.0
        clean = imprint(net, bank, positions, norm, ds, dev, cfg.imprint_scale * undo)
    model = net
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(net, device_ids=[dev.index] if dev.type == "cuda" else None)
    t0 = time.perf_counter()
    for epoch in range(start, cfg.epochs):
        opt = opt or make_opt()
        # Seeded per epoch (not per run) so that a resumed run draws what the full run would have.
        rng = np.random.default_rng([cfg.seed, epoch])
        torch.manual_seed(cfg.seed * 100003 + epoch)
        order = rng.permutation(n)
        per_rank = -(-n // world)
        mine = order[rank * per_rank:(rank + 1) * per_rank]
        if len(mine) < per_rank:  # equal step counts on every rank, or DDP deadlocks
            mine = np.concatenate([mine, order[: per_rank - len(mine)]])
        model.train()
        total, count = 0.0, 0
        for b in range(0, len(mine), cfg.batch_size):
            end = mine[b:b + cfg.batch_size]
            idx = jittered_windows(end, ds, rng, n, cfg.window_jitter)
            aug = rng.integers(0, a, size=idx.shape) if a > 1 else None
            wpos = None
            if positions is not None and norm is not None:
                wpos = _noisy_positions(positions, idx, norm, cfg, rng)
            x = build_inputs(bank, idx, aug, wpos, norm)
            if cfg.feature_noise > 0:
                x[..., : bank.shape[2]] += rng.normal(0, cfg.feature_noise, size=x[..., : bank.shape[2]].shape).astype(np.float32)
            y = soft_targets(end, n, cfg.label_sigma, cfg.label_radius)
            logits = model(torch.from_numpy(x).to(dev))
            loss = soft_cross_entropy(logits, torch.from_numpy(y).to(dev))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(end)
            count += len(end)
        history.append(total / max(count, 1))
        log.info("epoch %d/%d loss %.4f", epoch + 1, cfg.epochs, history[-1])
        if ckdir is not None and rank == 0:
            ckdir.mkdir(parents=True, exist_ok=True)
            state = {"epoch": epoch + 1, "model": net.state_dict(), "optimizer": opt.state_dict(),
                     "history": history, "model_config": mcfg.to_json(), "train_config": cfg.to_json()}
            _atomic_save(state, ckdir / f"epoch_{epoch + 1:03d}.pt")
            _atomic_save(state, ckdir / "last.pt")
            for old in sorted(ckdir.glob("epoch_*.pt"))[: -max(1, cfg.keep_checkpoints)]:
                old.unlink()
    if clean is not None and start == cfg.epochs:  # nothing trained after imprinting: its states stand
        with torch.no_grad():
            acc = float((net.head(clean).argmax(dim=1).cpu().numpy() == np.arange(n)).mean())
    else:
        acc = train_accuracy(net, bank[0], positions, norm, ds, dev)
    result = TrainResult(max(start, cfg.epochs), history[-1] if history else float("nan"), acc,
                         time.perf_counter() - t0, history)
    return net, result


def _noisy_positions(positions: np.ndarray, idx: np.ndarray, norm: PositionNormalizer, cfg: TrainConfig,
                     rng: np.random.Generator) -> np.ndarray:
    """(B, T, 2) raw window positions with training noise."""
    w = positions[idx].astype(np.float64)
    if norm.frame == "absolute" and cfg.position_noise_m > 0:
        w = w + rng.normal(0, cfg.position_noise_m, size=w.shape)
    if norm.frame == "relative" and cfg.position_scale_jitter > 0:
        s = 1.0 + rng.uniform(-cfg.position_scale_jitter, cfg.position_scale_jitter, size=(len(w), 1, 1))
        w = w[:, :1] + (w - w[:, :1]) * s
    return w


@torch.no_grad()
def train_accuracy(net: DeepSeqNet, desc: np.ndarray, positions: np.ndarray | None,
                   norm: PositionNormalizer | None, ds: int, dev: torch.device) -> float:
    """Exact-place top-1 accuracy on the clean reference windows (B, stride 1)."""
    net.eval()
    hits = 0
    for a, _, h in window_state_blocks(net, desc, positions, norm, ds, dev):
        pred = net.head(h).argmax(dim=1).cpu().numpy()
        hits += int((pred == np.arange(a, a + len(h))).sum())
    return hits / len(desc)


@torch.no_grad()
def window_state_blocks(net: DeepSeqNet, feats: np.ndarray, positions: np.ndarray | None,
                        norm: PositionNormalizer | None, ds: int, dev: torch.device, block: int = 1024,
                        ends: np.ndarray | None = None, prep=None):
    """Yield (start, idx (B, ds) window frame indices, last hidden states (B, H)) of the windows
    ending at every frame of feats (N, D), or at the frames ``ends``, in blocks of ``block``
    windows (``model.window_states``; positions (N, 2) metres, turned into features by ``norm``;
    prep: the network's ``model.prepare_lstm``, made here when None)."""
    from loop_closure.deepseqslam.model import input_projection, prepare_lstm, window_states
    from loop_closure.deepseqslam.windows import window_indices

    n = len(feats)
    ends = np.arange(n) if ends is None else np.asarray(ends, dtype=np.int64)
    prep = prepare_lstm(net) if prep is None else prep
    xp = input_projection(net, torch.from_numpy(np.ascontiguousarray(feats, dtype=np.float32)).to(dev), prep)
    for a in range(0, len(ends), block):
        idx = window_indices(n, ds, ends[a:a + block])
        pos = None if positions is None or norm is None else torch.from_numpy(norm(positions[idx])).to(dev)
        yield a, idx, window_states(net, xp, torch.from_numpy(idx).to(dev), pos, prep)
