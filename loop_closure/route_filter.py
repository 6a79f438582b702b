"""Route filter: place recognition with odometry in the map frame once relocalized.

A discrete Bayes filter (an HMM) over the places of the reference traversal. Its state is the
reference frame the query is at and its direction of travel along the reference route; between
two query frames the belief moves along the route by the distance the query's odometry reports
(never an absolute position), and each query frame's recognizer scores are its likelihood. The
posterior of the top place is the match confidence. Before the first confident match the belief
is flat (the system is lost); once relocalized, the odometry carries the position along the map
between matches, the "odometry in the map frame" input of DeepSeqSLAM's issue text. Any
recognizer's score rows work (DeepSeqSLAM's log-probabilities, SeqSLAM's, Delta's, single-frame).

1. Route: the reference positions (N, 2) metres give each place its arc length s (cumulative
   distance). Station stops (many frames at one s) are fine: mass spreads over them.
2. Predict: a place at s moves to s +- d (the direction layer's sign) with a distance error of
   sigma = hypot(distance_sigma_rel * d, distance_sigma_m); the kernel is the mean of three boxes of
   half-width sigma, 2 sigma and 3 sigma (a Gaussian-like bump with heavier tails), each normalised
   per source place, so mass that would leave the route ends is spread uniformly. Then
   ``turn`` of each direction layer's mass switches direction and ``kidnap`` of all mass restarts
   uniformly (recovers from a wrong lock).
3. Update: likelihood = trust * softmax(z / temperature) + (1 - trust) / N, with z the row's
   scores z-scored over the finite entries (one rule for every method's score scale; the
   softmax of the raw DeepSeqSLAM probabilities is far too confident across seasons).

Why by hand: filterpy's discrete Bayes filter convolves a fixed kernel on a regular grid; here the
grid is the reference's own frames, irregular in arc length with stops, and each step's kernel
depends on the odometry distance. The box kernels make a predict O(N log N) (cumulative sums and
``searchsorted``): ~1 ms for 3576 places.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from loop_closure.matching import TopKMatches, topk_rows


@dataclass(frozen=True)
class RouteFilterConfig:
    """distance_sigma_rel, distance_sigma_m: odometry distance error per step (fraction, metres);
    kidnap: probability per frame that the belief restarts uniformly; trust: weight of the
    recognizer in the likelihood (the rest is uniform); temperature: of the z-score softmax;
    turn: probability per frame of reversing direction along the route (0: forward only)."""

    distance_sigma_rel: float = 0.05
    distance_sigma_m: float = 20.0
    kidnap: float = 1e-3
    trust: float = 0.5
    temperature: float = 1.0
    turn: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("distance_sigma_rel", "kidnap", "turn"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"RouteFilterConfig.{name} must be in [0, 1), got {v!r}")
        if not self.distance_sigma_m > 0:
            raise ValueError(f"RouteFilterConfig.distance_sigma_m must be > 0, got {self.distance_sigma_m!r}")
        if not 0.0 < self.trust <= 1.0:
            raise ValueError(f"RouteFilterConfig.trust must be in (0, 1], got {self.trust!r}")
        if not self.temperature > 0:
            raise ValueError(f"RouteFilterConfig.temperature must be > 0, got {self.temperature!r}")


def route_arclength(positions: np.ndarray) -> np.ndarray:
    """(N, 2+) positions of the reference frames -> (N,) float64 cumulative distance along them."""
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 2 or len(p) < 2 or not np.isfinite(p[:, :2]).all():
        raise ValueError(f"route positions must be finite (N >= 2, 2), got shape {p.shape}")
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1))])


def step_distances(positions: np.ndarray) -> np.ndarray:
    """(M, 2+) odometry positions of the query frames -> (M,) distance travelled into each frame
    (0 for the first): only the relative motion is used, never the absolute position."""
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 2 or not np.isfinite(p[:, :2]).all():
        raise ValueError(f"odometry positions must be finite (M, 2), got shape {p.shape}")
    return np.concatenate([[0.0], np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)])


def zscore_likelihood(scores: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """(N,) scores, higher better (non-finite = impossible) -> (N,) float64 softmax of the z-scores
    / temperature; a row with no spread (or no finite entry) gives the uniform distribution."""
    s = np.asarray(scores, dtype=np.float64)
    ok = np.isfinite(s)
    if ok.sum() < 2:
        return np.full(len(s), 1.0 / len(s))
    mu, sd = s[ok].mean(), s[ok].std()
    if sd <= 0:
        return np.full(len(s), 1.0 / len(s))
    z = np.where(ok, (s - mu) / (sd * temperature), -np.inf)
    e = np.exp(z - z[ok].max())
    return e / e.sum()


class RouteFilter:
    """The filter over the N places of a reference route (see the module docstring).

    ref_positions: (N, 2) metres, the map's positions of the reference frames."""

    def __init__(self, ref_positions: np.ndarray, config: RouteFilterConfig = RouteFilterConfig()) -> None:
        self.s = route_arclength(ref_positions)
        self.cfg = config
        self.n = len(self.s)
        self.reset()

    def reset(self) -> None:
        """Lost: a flat belief over places and both directions."""
        layers = 2 if self.cfg.turn > 0 else 1
        self.belief = np.full((layers, self.n), 1.0 / (layers * self.n))

    def _shift(self, b: np.ndarray, shift: float, sigma: float) -> np.ndarray:
        """Mass of b (N,) moved by ``shift`` metres along the route with the box-mixture kernel."""
        s, out = self.s, np.zeros_like(b)
        for k in (1.0, 2.0, 3.0):
            w = k * sigma
            # per source: how many places lie within its target interval
            z = np.searchsorted(s, s + shift + w, "right") - np.searchsorted(s, s + shift - w, "left")
            src = np.where(z > 0, b / np.maximum(z, 1), 0.0)
            off_route = b[z == 0].sum()  # targets past either end of the route: spread uniformly
            c = np.concatenate([[0.0], np.cumsum(src)])
            # target r collects the sources r' with s_r' in [s_r - shift - w, s_r - shift + w]
            out += c[np.searchsorted(s, s - shift + w, "right")] - c[np.searchsorted(s, s - shift - w, "left")]
            out += off_route / self.n
        return out / 3.0

    def predict(self, distance: float) -> None:
        """Move the belief by an odometry step of ``distance`` metres (>= 0)."""
        d = float(distance)
        if not np.isfinite(d) or d < 0:
            raise ValueError(f"odometry step distance must be finite and >= 0, got {distance!r}")
        cfg = self.cfg
        sigma = float(np.hypot(cfg.distance_sigma_rel * d, cfg.distance_sigma_m))
        b = np.stack([self._shift(layer, sign * d, sigma) for layer, sign in zip(self.belief, (1.0, -1.0))])
        if len(b) == 2:
            b = (1.0 - cfg.turn) * b + cfg.turn * b[::-1]
        self.belief = (1.0 - cfg.kidnap) * b + cfg.kidnap / b.size

    def update(self, scores: np.ndarray) -> np.ndarray:
        """Weigh the belief by one query frame's scores (N,) -> the place posterior (N,)."""
        if len(scores) != self.n:
            raise ValueError(f"scores must have one entry per reference place ({self.n}), got {len(scores)}")
        cfg = self.cfg
        like = cfg.trust * zscore_likelihood(scores, cfg.temperature) + (1.0 - cfg.trust) / self.n
        b = self.belief * like
        self.belief = b / b.sum()
        return self.belief.sum(axis=0)

    def run(self, score_blocks: Iterable[tuple[int, np.ndarray]] | np.ndarray, distances: np.ndarray,
            k: int = 10) -> TopKMatches:
        """Filter a whole query traversal, from lost.

        score_blocks: an (M, N) score matrix, or (row_start, (B, N) block) pairs in row order;
        distances: (M,) odometry distance into each query frame (``step_distances``).
        Returns the posterior's top-k places per frame; confidence = posterior of the top place."""
        d = np.asarray(distances, dtype=np.float64)
        m = len(d)
        if isinstance(score_blocks, np.ndarray):
            score_blocks = [(0, score_blocks)]
        self.reset()
        k = min(k, self.n)
        idx = np.zeros((m, k), np.int64)
        sc = np.zeros((m, k), np.float32)
        t = 0
        for start, block in score_blocks:
            if start != t:
                raise ValueError(f"score blocks must come in row order: expected row {t}, got {start}")
            for row in np.asarray(block):
                if t >= m:
                    raise ValueError(f"more score rows than odometry distances ({m})")
                if t > 0:
                    self.predict(d[t])
                post = self.update(row)
                i, v = topk_rows(post[None], k)
                idx[t], sc[t] = i[0], v[0]
                t += 1
        if t != m:
            raise ValueError(f"{t} score rows for {m} odometry distances")
        return TopKMatches(idx, sc, sc[:, 0].astype(np.float64))


def score_blocks(recognizer, descriptors: np.ndarray, positions: np.ndarray | None = None):
    """(row_start, (B, N) scores) blocks of a query traversal for ``RouteFilter.run``: streamed
    log-probabilities where the recognizer has them (DeepSeqSLAM), else its whole score matrix."""
    blocks = getattr(recognizer, "log_prob_blocks", None)
    if blocks is not None:
        return blocks(descriptors, positions)
    return [(0, recognizer.match(descriptors, positions))]
