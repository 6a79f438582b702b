"""Route filter: place recognition with odometry in the map frame once relocalized.

A discrete Bayes filter (an HMM) along the reference traversal. Its state is the query's arc
length along the reference route (a regular grid, finer than the frames) and its direction of
travel; between two query frames the belief moves along the route by the distance the query's
odometry reports (never an absolute position), and each query frame's recognizer scores over the
reference places are its likelihood. The posterior of the top place is the match confidence.
Before the first confident match the belief is flat (the system is lost); once relocalized, the
odometry carries the position along the map between matches: the "odometry in the map frame"
input of the DeepSeqSLAM issue. Any recognizer's score rows work (DeepSeqSLAM's
log-probabilities, SeqSLAM's, Delta's, single-frame).

1. Route: the reference positions (N, 2) metres give each place its arc length s (cumulative
   distance); the grid has cells of ``resolution_m`` (default 1/8 of the median spacing of the
   places). Each cell looks like its nearest place; places that share a cell (a station stop)
   look like their mean and report the best-scoring of them.
2. Predict: every cell moves by +d (forward layer) or -d (reverse layer) with a Gaussian
   distance error of sigma = hypot(distance_sigma_rel * d, distance_sigma_m) (the kernel's mean
   is exactly d, also when sigma is under a cell); mass pushed past the route's ends restarts
   uniformly. Then ``turn`` of each layer's mass switches direction and ``kidnap`` of all mass
   restarts uniformly (recovers from a wrong lock). Measured cost: ~4 ms a frame for 3576 places
   (28,600 cells); it grows with the route's length in cells (a 35,768-place route at 3 m cells:
   ~30 ms a frame).
3. Update: likelihood = trust * softmax(z / temperature) + (1 - trust) / N, with z the row's
   scores robustly z-scored (median, MAD) over the finite entries (one rule for every method's
   score scale; the raw DeepSeqSLAM probabilities are far too confident across seasons).

Why a grid, not the frames as states: snapping the belief to the nearest frame every step throws
away where between two frames the query is, and a route with regular appearance aliasing then
never separates its copies (tested). Why by hand: filterpy's discrete Bayes filter convolves a
fixed kernel, but here each step's shift and blur depend on the odometry distance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np
from scipy.ndimage import correlate1d

from loop_closure.matching import TopKMatches, topk_rows


@dataclass(frozen=True)
class RouteFilterConfig:
    """distance_sigma_rel, distance_sigma_m: odometry distance error per step (fraction, metres);
    kidnap: probability per frame that the belief restarts uniformly; trust: weight of the
    recognizer in the likelihood (the rest is uniform); temperature: of the z-score softmax;
    turn: probability per frame of reversing direction along the route (0: forward only)."""

    distance_sigma_rel: float = 0.05
    distance_sigma_m: float = 5.0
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
    return np.cumsum(step_distances(p))


def step_distances(positions: np.ndarray) -> np.ndarray:
    """(M, 2+) odometry positions of the query frames -> (M,) distance travelled into each frame
    (0 for the first): only the relative motion is used, never the absolute position."""
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 2 or not np.isfinite(p[:, :2]).all():
        raise ValueError(f"odometry positions must be finite (M, 2), got shape {p.shape}")
    return np.concatenate([[0.0], np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)])


def zscore_likelihood(scores: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """(N,) scores, higher better (non-finite = impossible) -> (N,) float64 softmax of the robust
    z-scores / temperature; a row with no spread (or no finite entry) gives the uniform distribution."""
    s = np.asarray(scores, dtype=np.float64)
    ok = np.isfinite(s)
    if ok.sum() < 2:
        return np.full(len(s), 1.0 / len(s))
    # robust centre and scale (median, MAD): a method's sentinel scores (e.g. SeqSLAM's float32
    # minimum where no trajectory fits) must not set the scale
    mu = np.median(s[ok])
    sd = 1.4826 * np.median(np.abs(s[ok] - mu))
    if not sd > 0:
        sd = s[ok].std()
    if not sd > 0:
        return np.full(len(s), 1.0 / len(s))
    z = np.where(ok, (s - mu) / (sd * temperature), -np.inf)
    e = np.exp(z - z[ok].max())
    return e / e.sum()


class RouteFilter:
    """The filter along a reference route (see the module docstring).

    ref_positions: (N, 2) metres, the map's positions of the reference frames; resolution_m: grid
    cell (None: 1/8 of the median distance between consecutive moving frames)."""

    def __init__(self, ref_positions: np.ndarray, config: RouteFilterConfig = RouteFilterConfig(),
                 resolution_m: float | None = None) -> None:
        self.s = route_arclength(ref_positions)
        self.cfg = config
        self.n = len(self.s)
        if not self.s[-1] > 0:
            raise ValueError("route positions: all reference frames are at one place (a route needs length)")
        gaps = np.diff(self.s)
        moving = gaps[gaps > 1e-6]
        if resolution_m is None:
            resolution_m = float(np.median(moving)) / 8.0 if len(moving) else 1.0
        if not resolution_m > 0:
            raise ValueError(f"resolution_m must be > 0, got {resolution_m!r}")
        self.res = float(resolution_m)
        self.cells = int(np.floor(self.s[-1] / self.res)) + 1
        centre = (np.arange(self.cells) + 0.5) * self.res
        right = np.clip(np.searchsorted(self.s, centre), 1, self.n - 1)
        self._nearest = np.where(centre - self.s[right - 1] <= self.s[right] - centre, right - 1, right)
        # places sharing a cell (stops, dense stretches; see update()): their indices, sorted by
        # cell, the group (0..G-1) of each and the size of each group
        cell_of = np.minimum((self.s / self.res).astype(np.int64), self.cells - 1)
        self._shared = np.flatnonzero(np.bincount(cell_of, minlength=self.cells)[cell_of] > 1)
        _, self._group, self._group_size = np.unique(cell_of[self._shared], return_inverse=True, return_counts=True)
        self.reset()

    def reset(self) -> None:
        """Lost: a flat belief over the route and both directions."""
        layers = 2 if self.cfg.turn > 0 else 1
        self.belief = np.full((layers, self.cells), 1.0 / (layers * self.cells))

    def _kernel(self, distance: float) -> tuple[int, np.ndarray]:
        """The step's transition as (whole-cell shift i, kernel over cells i - h .. i + h): the
        Gaussian blur of the odometry's distance error sampled on the cells, split between
        offsets 0 and 1 by the fractional rest of d. Its mean is exactly d in cells whatever the
        blur (a Gaussian sampled at the fractional offset alone rounds the move to the nearest
        cell once sigma is under ~0.6 cells: 10 m steps on 30 m cells would never move)."""
        cfg = self.cfg
        sigma = float(np.hypot(cfg.distance_sigma_rel * distance, cfg.distance_sigma_m)) / self.res
        cells = distance / self.res
        i = int(np.floor(cells))
        frac = cells - i
        half = int(np.ceil(4.0 * sigma)) + 1
        x = np.arange(-half, half + 1, dtype=np.float64)
        g = np.exp(-0.5 * (x / sigma) ** 2)
        g /= g.sum()
        k = (1.0 - frac) * g
        k[1:] += frac * g[:-1]  # the same blur one cell further
        return i, k

    def predict(self, distance: float) -> None:
        """Move the belief by an odometry step of ``distance`` metres (>= 0): forward layer by +d,
        reverse layer by -d, blurred by the distance error; mass leaving the route restarts
        uniformly, then the turn and kidnap mixing."""
        d = float(distance)
        if not np.isfinite(d) or d < 0:
            raise ValueError(f"odometry step distance must be finite and >= 0, got {distance!r}")
        cfg, c = self.cfg, self.cells
        shift, k = self._kernel(d)
        half = len(k) // 2
        out = np.zeros_like(self.belief)
        for layer, sign in enumerate((1, -1)[:len(self.belief)]):
            # out[j] = sum_t k[t] b[j - sign*shift - (t - half)]: blur (correlate with the mirrored
            # kernel) then move by whole cells; beyond the ends counts as zero
            blurred = correlate1d(self.belief[layer], k[::-1] if sign > 0 else k, mode="constant", cval=0.0)
            off = sign * shift
            if abs(off) < c:
                if off >= 0:
                    out[layer, off:] = blurred[:c - off]
                else:
                    out[layer, :c + off] = blurred[-off:]
        lost = 1.0 - out.sum()  # mass pushed past the route's ends
        if len(out) == 2:
            out = (1.0 - cfg.turn) * out + cfg.turn * out[::-1]
        out *= 1.0 - cfg.kidnap
        out += (cfg.kidnap + (1.0 - cfg.kidnap) * lost) / out.size
        self.belief = out

    def update(self, scores: np.ndarray) -> np.ndarray:
        """Weigh the belief by one query frame's scores (N,) -> the posterior of each place (N,):
        a cell's mass goes to the place it looks like."""
        if len(scores) != self.n:
            raise ValueError(f"scores must have one entry per reference place ({self.n}), got {len(scores)}")
        cfg = self.cfg
        like = cfg.trust * zscore_likelihood(scores, cfg.temperature) + (1.0 - cfg.trust) / self.n
        place_like, place_rep = like, np.arange(self.n)
        if len(self._shared):
            # places sharing a cell (a stop) look like their mean (each is equally likely the one
            # the query is at; their max would make stops attract the belief) and report their
            # best one, in the shared cell and in every cell whose nearest place is one of them
            idx, group = self._shared, self._group
            mean = np.bincount(group, weights=like[idx]) / self._group_size
            order = np.lexsort((-like[idx], group))  # by group, best first
            first = np.unique(group[order], return_index=True)[1]
            place_like, place_rep = like.copy(), place_rep.copy()
            place_like[idx], place_rep[idx] = mean[group], idx[order[first]][group]
        cell_like = place_like[self._nearest]
        rep = place_rep[self._nearest]
        b = self.belief * cell_like
        self.belief = b / b.sum()
        return np.bincount(rep, weights=self.belief.sum(axis=0), minlength=self.n)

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
    where the recognizer streams them (DeepSeqSLAM's log-probabilities, single-frame, Delta), else
    its whole (M, N) score matrix (SeqSLAM, whose centred search needs the neighbouring rows)."""
    blocks = getattr(recognizer, "score_blocks", None)
    if blocks is not None:
        return blocks(descriptors, positions)
    return [(0, recognizer.match(descriptors, positions))]
