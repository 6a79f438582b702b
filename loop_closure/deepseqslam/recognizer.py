"""DeepSeqSLAM as a loop_closure.PlaceRecognizer: fit on a reference traversal, name places of
query windows. Scores are softmax probabilities over the N reference places (rows sum to 1).

Recipe (measured on every pair of benchmarks/generalization.py; Nordland in benchmarks/nordland.py):
1. descriptors projected on ``whiten`` = hidden // ds principal axes of the reference (not centred:
   ``center``), scaled by variance^(-whiten_power / 2) (1 whitens; 0 for CNN embeddings, see
   ``slam.pipeline.recognition.DEFAULT_PARAMS``), L2-normalised x sqrt(K);
2. the LSTM starts as a linear sequence embedder (``integrator_init``: open gates, input gain
   ``gains.LINEAR_GAIN`` so the cell's tanh stays linear; the
   ``integrator_layout`` "slots" recurrence shifts the state by one frame's units per step), so a
   window's hidden state is its ds projected frames side by side, and the cosine of two windows is
   the diagonal sum of their frames' cosines (no cross terms; ``train.integrator_init``);
3. the classifier is imprinted (``imprint``): row j = the mean normalised hidden state of reference
   window j over the real and the augmented copies of the reference images;
4. optional cross-entropy epochs (Adam; soft targets, noise, jitter available) refine it. On one
   traversal they overfit appearance and lowered cross-season AUC, so the default is 0 epochs.
GPS modes (``position_frame="absolute"``: min-max [-1, 1] x ``position_scale``, default 1 as in
the paper; the public code's 1000 gives the same network here) use the same recipe, plus
``position_gain``: every LSTM cell input starts as a soft step of the position across the route
(``train.position_ridges``), so the imprinted templates carry the position. Without it the default
init cannot resolve places by position (measured on Nordland, 1200 frames, gt, ds 2, 8 epochs of
the paper's random-init recipe: scale 1000 train accuracy 0.26 / AUC 0.28; scale 1: 0.85 / 0.09,
the visual part fitted and the position ignored; with the position steps 0.77 / 0.83; imprinted
with them, 0 epochs: 0.96 / 0.92).
The position input is described in ``windows.py`` (``relative`` = odometry, None = none).
"""

from __future__ import annotations

import logging
import math
import numbers
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from loop_closure.base import PlaceMatch, QueryWindow, ranked_match
from loop_closure.matching import TopKMatches
from loop_closure.deepseqslam.motion import DEFAULT_MOTION_SIGMA_M, motion_logits  # noqa: F401 (re-exported)
from loop_closure.deepseqslam.gains import LINEAR_GAIN, REFERENCE_GAIN
from loop_closure.deepseqslam.windows import window_shapes

log = logging.getLogger(__name__)

# Defaults per position frame: absolute [-1, 1] (the paper; the public code's x1000 is
# position_scale=1000); relative: metres / 1 km.
DEFAULT_POSITION_SCALE = {"absolute": 1.0, "relative": 1000.0}
# Soft position steps for absolute positions, tanh units per km. Nordland summer->winter, full
# 3576 frames, 8 augmented copies, AUC: ds 2 gt gain 1 / 3 / 10 / 30 -> 0.938 / 0.953 / 0.953 /
# 0.953; ds 10 gt gain 3 / 10 -> 0.975 / 0.984; ds 2 gps:20 gain 3 / 10 -> 0.951 / 0.954 (1200
# frames, no copies, ds 2 gt: gain 0 -> 0.40). Exact-place train accuracy falls with the gain
# (0.76 / 0.75 / 0.69 / 0.57 at ds 2): steeper steps tie neighbouring frames, e.g. station stops.
DEFAULT_POSITION_GAIN = 10.0


@dataclass
class DeepSeqSLAMSettings:
    """Everything that defines a DeepSeqSLAM besides its weights (saved with the model)."""

    ds: int = 10
    hidden: int = 512
    epochs: int | None = None
    lr: float = 1e-3
    batch_size: int = 64
    weight_decay: float = 0.0
    seed: int = 0
    device: str = "cpu"
    position_frame: str | None = None
    position_scale: float | None = None
    label_sigma: float = 0.0
    label_radius: int = 0
    feature_noise: float = 0.0
    input_dropout: float = 0.0
    window_jitter: int = 0
    position_noise_m: float = 0.0
    position_scale_jitter: float = 0.0
    whiten: int | str | None = "auto"  # PCA dims per frame; None: off; auto: hidden // ds - position dims
    whiten_power: float = 1.0  # the PCA axes scaled by variance^(-power / 2): 1 whitens, 0 only projects
    center: bool | None = None  # subtract the reference mean first; None: only without imprinting (_fit_features)
    integrator_layout: str = "slots"  # train.integrator_init: slots | rotation
    forget_bias: float = 0.0
    integrator_init: float | None = None
    position_gain: float | None = None  # tanh units per km (absolute positions); None: by frame
    imprint: bool | None = None
    imprint_scale: float = 30.0
    motion_sigma_m: float | str | None = None  # relative positions: window-shape term, metres or "auto"; 0: off
    search: str = "auto"  # place search over the last layer: exact | faiss | auto (loop_closure.search)
    search_params: dict = field(default_factory=dict)  # loop_closure.search.SearchConfig fields
    extra: dict = field(default_factory=dict)


def _non_negative(x) -> bool:
    """A finite real number >= 0 (not a bool)."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x) and x >= 0


class DeepSeqSLAM:
    """CNN descriptor + position -> LSTM(hidden) -> N-way classifier over the reference places.

    ds: window length (frames); hidden: LSTM units (paper 512); epochs: cross-entropy epochs
    (None: 0 with imprinting, 30 without); the remaining keywords are ``DeepSeqSLAMSettings`` /
    ``train.TrainConfig`` fields (None for imprint / integrator_init / position_gain /
    position_scale: the defaults above). ``checkpoint_dir``/``resume`` make fit
    write a checkpoint every epoch and continue from the last one.
    """

    name = "deepseqslam"

    def __init__(self, ds: int = 10, hidden: int = 512, epochs: int | None = None, lr: float = 1e-3,
                 checkpoint_dir: str | Path | None = None, resume: bool = False, block_rows: int = 1024,
                 **settings) -> None:
        if ds < 1:
            raise ValueError(f"ds must be >= 1, got {ds}")
        self.settings = DeepSeqSLAMSettings(ds=ds, hidden=hidden, epochs=epochs, lr=lr, **settings)
        s = self.settings
        if s.position_frame is not None and s.position_scale is None:
            s.position_scale = DEFAULT_POSITION_SCALE[s.position_frame]
        # The season-robust recipe in every position mode: imprinted sequence-template start, no
        # gradient epochs (with absolute positions also the position steps, position_gain).
        if s.whiten == "auto":
            # One hidden state holds the ds frames side by side (integrator slots): each frame gets
            # hidden // ds units, its PCA dims plus the position inputs. A power of two above that
            # (the former rule: 128 at ds 5, 64 at ds 10 for 512 units) overlaps the frames.
            s.whiten = max(1, hidden // ds - (2 if s.position_frame else 0))
        elif s.whiten is not None and (not isinstance(s.whiten, int) or s.whiten < 1):
            raise ValueError(f"whiten must be a positive int, 'auto' or None; got {s.whiten!r}")
        absolute = s.position_frame == "absolute"
        if s.position_gain is None:
            s.position_gain = DEFAULT_POSITION_GAIN if absolute else 0.0
        if s.motion_sigma_m is None:
            s.motion_sigma_m = DEFAULT_MOTION_SIGMA_M if s.position_frame == "relative" else 0.0
        elif s.motion_sigma_m != "auto" and not _non_negative(s.motion_sigma_m):
            raise ValueError(f"motion_sigma_m must be 'auto' or metres >= 0, got {s.motion_sigma_m!r}")
        elif s.motion_sigma_m and s.position_frame != "relative":
            raise ValueError(f"motion_sigma_m={s.motion_sigma_m!r} needs odometry positions (--positions odometry, "
                             f"position_frame='relative'), got position_frame={s.position_frame!r}")
        if s.motion_sigma_m != "auto":
            s.motion_sigma_m = float(s.motion_sigma_m)
        if s.imprint is None:
            s.imprint = True
        if s.center is None:  # the imprinted matcher compares uncentred cosines; a random start trains on centred inputs
            s.center = not s.imprint
        if s.epochs is None:
            s.epochs = 0 if s.imprint else 30
        if s.integrator_init is None:
            # linear for the imprinted matcher; the reference gain where the position steps need
            # tanh or where gradient epochs follow (Adam's steps are sized for its weights; gains.py)
            linear = s.imprint and s.epochs == 0 and not s.position_gain
            s.integrator_init = LINEAR_GAIN if linear else REFERENCE_GAIN
        self._search_config()  # validates search / search_params
        self.ds = ds
        self.checkpoint_dir = None if checkpoint_dir is None else str(checkpoint_dir)
        self.resume = resume
        self.block_rows = block_rows
        self.net = None
        self.mean: np.ndarray | None = None
        self.proj: np.ndarray | None = None
        self.norm = None
        self.ref_shapes: np.ndarray | None = None  # (N, 2 ds) reference window shapes (motion term)
        self.train_result = None
        self._cache = None  # inference.InferenceCache of self.net: prepared weights, live stream, place index

    # -- preprocessing --------------------------------------------------------------------------
    def _fit_features(self, d: np.ndarray) -> None:
        """Reference statistics: mean (D,), and with ``whiten`` = k the PCA projection (D, k) scaled
        to unit variance per component. Whitening fitted on the reference alone flattens the few
        dominant appearance directions (illumination, season): single-frame recall@1 summer->winter
        on Nordland patchnorm goes 12% -> 23% (k = 512)."""
        # Not centred by default: the mean of one reference traversal is its own places' mean; the
        # diagonal match on centred projections lost to the uncentred ones in 28 of 30 cases (5
        # pairs of benchmarks/generalization.py x patchnorm / MobileNet x ds 3, 5, 10).
        self.mean = d.mean(axis=0) if self.settings.center else np.zeros(d.shape[1], np.float32)
        k = self.settings.whiten
        self.proj = None
        if k:
            x = (d - self.mean).astype(np.float64)
            k = min(int(k), min(x.shape) - 1)
            # Eigen-decompose the smaller Gram matrix (N, N) or (D, D): much cheaper than an SVD;
            # one BLAS thread, since LAPACK's threads thrash on shared cores (measured 6x slower).
            from threadpoolctl import threadpool_limits

            with threadpool_limits(1):
                var, vecs = self._eig(x, k)
            self.proj = (vecs * (var + 1e-6 * var[0]) ** (-0.5 * self.settings.whiten_power)).astype(np.float32)

    @staticmethod
    def _eig(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-k principal variances (k,) and directions (D, k) of centred data x (N, D)."""
        if x.shape[0] < x.shape[1]:
            var, u = np.linalg.eigh(x @ x.T)
            var, u = var[::-1][:k], u[:, ::-1][:, :k]
            return var / len(x), x.T @ u / np.sqrt(np.maximum(var, 1e-12))
        var, vecs = np.linalg.eigh(x.T @ x / len(x))
        return var[::-1][:k], vecs[:, ::-1][:, :k]

    def _features(self, descriptors: np.ndarray) -> np.ndarray:
        """(..., D) -> (..., K) float32: centred on the reference mean, whitened (when set), unit L2
        norm x sqrt(K) (unit variance per element, the scale an LSTM is initialised for)."""
        x = np.asarray(descriptors, dtype=np.float32) - self.mean
        if self.proj is not None:
            x = x @ self.proj
        nrm = np.linalg.norm(x, axis=-1, keepdims=True)
        return (x / np.maximum(nrm, 1e-12) * np.sqrt(x.shape[-1])).astype(np.float32)

    def _check_positions(self, positions: np.ndarray | None, n: int, what: str) -> np.ndarray | None:
        frame = self.settings.position_frame
        if frame is None:
            if positions is not None:
                raise ValueError(f"{what}: positions given but this DeepSeqSLAM has position_frame=None")
            return None
        if positions is None:
            raise ValueError(f"{what}: this DeepSeqSLAM was built with position_frame={frame!r}: give positions (N, 2)")
        p = np.asarray(positions, dtype=np.float64)
        if p.shape != (n, 2):
            raise ValueError(f"{what}: positions must be ({n}, 2), got {p.shape}")
        return p

    # -- PlaceRecognizer ------------------------------------------------------------------------
    def fit(self, descriptors: np.ndarray, positions: np.ndarray | None = None,
            augmented: np.ndarray | None = None):
        """Train on the reference. descriptors (N, D); positions (N, 2) metres or None; augmented
        (A, N, D) optional descriptors of augmented copies of the reference images (each frame of a
        training window picks one of the A + 1 copies at random). Returns train.TrainResult."""
        from loop_closure.deepseqslam.model import ModelConfig
        from loop_closure.deepseqslam.train import TrainConfig, train
        from loop_closure.deepseqslam.windows import PositionNormalizer

        d = np.asarray(descriptors, dtype=np.float32)
        if d.ndim != 2 or len(d) < 2:
            raise ValueError(f"descriptors must be (N, D) with N >= 2, got {d.shape}")
        s = self.settings
        p = self._check_positions(positions, len(d), "fit")
        self._cache = None
        self._fit_features(d)
        bank = self._features(d)[None]
        if augmented is not None:
            aug = np.asarray(augmented, dtype=np.float32)
            if aug.ndim != 3 or aug.shape[1:] != d.shape:
                raise ValueError(f"augmented must be (A, {d.shape[0]}, {d.shape[1]}), got {aug.shape}")
            bank = np.concatenate([bank, self._features(aug)], axis=0)
        self.norm = None if p is None else PositionNormalizer(s.position_frame, float(s.position_scale)).fit(p)
        self.ref_shapes = None if not s.motion_sigma_m else window_shapes(p, self.ds)
        mcfg = ModelConfig(bank.shape[2], 0 if p is None else 2, s.hidden, len(d), s.input_dropout)
        # Every TrainConfig field that the settings hold is taken from them (one list of names).
        shared = {f.name: getattr(s, f.name) for f in fields(TrainConfig) if hasattr(s, f.name)}
        tcfg = TrainConfig(**shared, checkpoint_dir=self.checkpoint_dir, resume=self.resume)
        self.net, self.train_result = train(bank, p, self.norm, self.ds, mcfg, tcfg)
        self.net.eval()
        log.info("DeepSeqSLAM trained: %d places, %d epochs, train accuracy %.3f, %.1f s", len(d),
                 self.train_result.epochs, self.train_result.train_accuracy, self.train_result.seconds)
        return self.train_result

    @property
    def places(self) -> int:
        self._need_fit()
        return self.net.cfg.places

    def _need_fit(self) -> None:
        if self.net is None:
            raise RuntimeError("DeepSeqSLAM: call fit() or load() first")

    def _search_config(self):
        from loop_closure.search import SearchConfig

        return SearchConfig.of(self.settings.search, self.settings.search_params)

    def _inference(self):
        """The network's inference cache (made on first use, remade for a new network)."""
        from loop_closure.deepseqslam.inference import InferenceCache

        if self._cache is None or self._cache.net is not self.net:
            self._cache = InferenceCache(self.net)
        return self._cache

    def _states(self, descriptors: np.ndarray, positions: np.ndarray | None, ends: np.ndarray | None = None,
                use_motion: bool = True):
        """Yield (row_start, last hidden states (B, H), motion logits (B, N) or None) of the windows
        ending at each query frame (or at the frames ``ends``), in blocks of ``block_rows``
        (``model.window_states``); torch float32. Windows clipped at the traversal's start (fewer
        than ds real frames) get no motion term: their repeated first frame would look like a
        standing vehicle."""
        import torch

        from loop_closure.deepseqslam.train import window_state_blocks

        self._need_fit()
        d = np.asarray(descriptors, dtype=np.float32)
        if d.ndim != 2 or d.shape[1] != len(self.mean) or len(d) == 0:
            raise ValueError(f"descriptors must be (M >= 1, {len(self.mean)}), got {d.shape}")
        p = self._check_positions(positions, len(d), "match")
        dev = next(self.net.parameters()).device
        shapes = shapes_sq = None
        if self.settings.motion_sigma_m and use_motion:
            if self.ref_shapes is None:
                raise RuntimeError("DeepSeqSLAM: motion_sigma_m is set but the model has no reference window "
                                   "shapes (fitted or saved without them): refit")
            shapes = torch.from_numpy(self.ref_shapes).to(dev)
            shapes_sq = (shapes * shapes).sum(dim=1)
        for a, idx, h in window_state_blocks(self.net, self._features(d), p, self.norm, self.ds, dev,
                                             self.block_rows, ends, self._inference().lstm()):
            motion = None
            if shapes is not None:
                sq = torch.from_numpy(window_shapes(p, self.ds, idx)).to(dev)
                motion = motion_logits(sq, shapes, shapes_sq, self.ds, self.settings.motion_sigma_m)
                # windows ending before frame ds - 1 are clipped at the start (see the docstring)
                motion[torch.from_numpy(idx[:, -1] < self.ds - 1).to(dev)] = 0.0
            yield a, h, motion

    def _blocks(self, descriptors: np.ndarray, positions: np.ndarray | None, log: bool = False):
        """Yield (row_start, probabilities (B, N) float32) over the query traversal (their logs
        with ``log``, which do not underflow)."""
        import torch

        f = torch.log_softmax if log else torch.softmax
        with torch.no_grad():
            for a, h, motion in self._states(descriptors, positions):
                logits = self.net.head(h)
                yield a, f(logits if motion is None else logits + motion, dim=1).cpu().numpy()

    def score_blocks(self, descriptors: np.ndarray, positions: np.ndarray | None = None):
        """Yield (row_start, log-probabilities (B, N) float32) of the windows ending at each query
        frame, ``block_rows`` rows at a time (what ``loop_closure.route_filter`` consumes; logs,
        since the probabilities underflow)."""
        return self._blocks(descriptors, positions, log=True)

    def match(self, descriptors: np.ndarray, positions: np.ndarray | None = None) -> np.ndarray:
        """Scores (M, N) float32: softmax probabilities of the window ending at each query frame
        (the first ds-1 windows repeat the first frame)."""
        from loop_closure.matching import collect_full

        return collect_full(self._blocks(descriptors, positions), len(descriptors), self.places)

    def match_topk(self, descriptors: np.ndarray, positions: np.ndarray | None = None, k: int = 10) -> TopKMatches:
        """Top-k places per query frame without holding (M, N): blocks of ``block_rows`` rows;
        scores = softmax probabilities, confidence = top-1 probability (with the FAISS search: the
        softmax over the retrieved candidates, see ``inference``)."""
        return self._topk(descriptors, positions, k)

    def _topk(self, descriptors: np.ndarray, positions: np.ndarray | None, k: int, ends: np.ndarray | None = None,
              use_motion: bool = True) -> TopKMatches:
        m = len(descriptors) if ends is None else len(ends)
        idx = np.zeros((m, min(k, self.places)), np.int64)
        sc = np.zeros(idx.shape, np.float32)
        for a, h, motion in self._states(descriptors, positions, ends, use_motion):
            idx[a:a + len(h)], sc[a:a + len(h)] = self._head_search(h, k, motion)
        return TopKMatches(idx, sc, sc[:, 0].astype(np.float64))

    def _head_search(self, h, k: int, motion=None) -> tuple[np.ndarray, np.ndarray]:
        from loop_closure.deepseqslam.inference import head_search

        return head_search(self.net, h, k, motion, self._search_config(), self._inference())

    def query(self, window: QueryWindow) -> PlaceMatch:
        """The place named by one window (ds, D) (shorter windows are padded with their first frame
        and get no motion term); only the window ending at the last frame is scored. Without
        positions or with absolute ones its state is streamed (``inference.WindowStream``: when the
        window is the previous one moved a frame on, one step of the windows in flight)."""
        self._need_fit()
        d = np.asarray(window.descriptors, dtype=np.float32)
        if d.ndim != 2 or len(d) == 0 or d.shape[1] != len(self.mean):
            raise ValueError(f"query window {window.query_idx}: descriptors must be (T >= 1, {len(self.mean)}), "
                             f"got {d.shape}")
        p = None if window.positions is None else np.asarray(window.positions)
        full = len(d) >= self.ds
        if not full:
            pad = self.ds - len(d)
            d = np.concatenate([np.repeat(d[:1], pad, 0), d])
            p = None if p is None else np.concatenate([np.repeat(p[:1], pad, 0), p])
        d, p = d[-self.ds:], None if p is None else p[-self.ds:]
        if self.settings.position_frame == "relative":  # per-window position features: no stream
            top = self._topk(d, p, max(1, window.candidates), np.array([self.ds - 1]), full)
            return ranked_match(window, top.idx[0], float(top.confidence[0]))
        p = self._check_positions(p, len(d), "query")
        raw = d.astype(np.float64) if p is None else np.concatenate([d.astype(np.float64), p], axis=1)
        h = self._inference().stream(self.ds).state(raw, self._gate_inputs)
        idx, prob = self._head_search(h, max(1, window.candidates))
        row = None
        if window.scores and self._search_config().resolve(self.places) == "exact":
            import torch

            with torch.no_grad():  # N x H more, next to the search's own N x H: the row match() gives
                row = torch.softmax(self.net.head(h), dim=1)[0].cpu().numpy()
        return ranked_match(window, idx[0], float(prob[0, 0]), row)

    def _gate_inputs(self, raw: np.ndarray):
        """Gate pre-activations (n, 4H) torch of frames' raw inputs (n, D [+ 2 positions]): what
        ``model.input_projection`` (+ the position input) gives each frame of a window."""
        import torch

        prep = self._inference().lstm()
        dev = prep.bias.device
        dim = len(self.mean)
        feats = torch.from_numpy(self._features(raw[:, :dim])).to(dev)
        xp = torch.addmm(prep.bias, feats, prep.w_in_t)
        if raw.shape[1] > dim:  # absolute positions: the same features in every window
            xp.addmm_(torch.from_numpy(self.norm(raw[None, :, dim:])[0]).to(dev), prep.w_pos_t)
        return xp

    # -- persistence ----------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """One file: weights, network shape, settings, descriptor mean, position normaliser."""
        import torch

        self._need_fit()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        state = {"format": "deepseqslam-v1", "model": self.net.state_dict(), "model_config": self.net.cfg.to_json(),
                 "settings": asdict(self.settings), "mean": self.mean, "proj": self.proj,
                 "norm": None if self.norm is None else self.norm.to_json(), "ref_shapes": self.ref_shapes,
                 "train": None if self.train_result is None else asdict(self.train_result)}
        tmp = path.with_name(path.name + ".tmp")
        torch.save(state, tmp)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu") -> "DeepSeqSLAM":
        import torch

        from loop_closure.deepseqslam.model import DeepSeqNet, ModelConfig
        from loop_closure.deepseqslam.windows import PositionNormalizer

        state = torch.load(Path(path), map_location=device, weights_only=False)
        if not isinstance(state, dict) or state.get("format") != "deepseqslam-v1":
            raise ValueError(f"{path}: not a DeepSeqSLAM model file (expected format deepseqslam-v1)")
        s = dict(state["settings"])
        s["device"] = device
        s.setdefault("motion_sigma_m", 0.0)  # files from before the motion term were used without it
        s.setdefault("center", True)  # files from before these settings: centred, rotation layout
        s.setdefault("integrator_layout", "rotation")
        obj = cls(**s)
        obj.net = DeepSeqNet(ModelConfig(**state["model_config"])).to(device)
        obj.net.load_state_dict(state["model"])
        obj.net.eval()
        obj.mean = np.asarray(state["mean"], dtype=np.float32)
        obj.proj = None if state["proj"] is None else np.asarray(state["proj"], dtype=np.float32)
        obj.norm = None if state["norm"] is None else PositionNormalizer.from_json(state["norm"])
        shapes = state.get("ref_shapes")
        obj.ref_shapes = None if shapes is None else np.asarray(shapes, dtype=np.float32)
        if obj.settings.motion_sigma_m and obj.ref_shapes is None:
            raise ValueError(f"{path}: motion_sigma_m={obj.settings.motion_sigma_m!r} but the file holds no "
                             "reference window shapes: refit the model")
        return obj
