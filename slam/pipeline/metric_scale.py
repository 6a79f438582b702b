"""Metric scale for a scale-free odometry source (monocular VO) from absolute positions (GPS).

A monocular chain is in arbitrary units that drift along the traversal (the town at 256x192: 1.3x
the true step at the start, 0.2x forty frames later). Fused as if metric beside GPS factors, its
steps' information (PnP's, in its own units) holds the graph to the wrong size: the day map built
that way was 129 m long for a 1,266 m route, 123 m off in the median. Here each step is given the
scale of the chain against the GPS fixes around it:

* the window of fixes grows around the frame (``causal``: only fixes up to the frame, as a session
  has them) until the fixes span ``span_sigmas`` x the fixes' sigma in the ground plane: the
  window follows the GPS's own noise and the vehicle's speed, not a frame count;
* the scale is the similarity (Umeyama with scale) of the chain's positions onto the fixes;
* the step keeps its own information, transformed to the new units (translation / s), plus the
  scale's uncertainty along the step (not across it: the direction is still measured, and with the
  fixes it is what makes the heading observable): sigma_s / s of the fit (the residual over the
  span) times the step length, floored at ``min_rel_sigma``.

Written here, not taken from a library: evo's Umeyama aligns whole trajectories, this is a windowed
fit per frame with its own uncertainty; GTSAM has no Sim(3) odometry factor in its Python wrapper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ScaleFit:
    """scale: metres per chain unit at each frame (N,); rel_sigma (N,): its relative 1-sigma;
    fixes (N,): how many fixes the frame's window held (0: no estimate, the nearest one is used);
    frames (N,): how many frames that window spans (the steps that share the scale's error);
    speed (N,): the fixes' travel per frame over it (m)."""

    scale: np.ndarray
    rel_sigma: np.ndarray
    fixes: np.ndarray
    frames: np.ndarray
    speed: np.ndarray


def similarity_scale(chain_pts: np.ndarray, fix_pts: np.ndarray) -> tuple[float, float]:
    """(scale, relative sigma) of the similarity (Umeyama) mapping chain_pts (n, d) onto fix_pts
    (n, d). In 3-D: the chain lives in its first body frame, the fixes in the map's; a straight
    window (rank 1) still fixes the scale."""
    a = chain_pts - chain_pts.mean(axis=0)
    b = fix_pts - fix_pts.mean(axis=0)
    va = float((a ** 2).sum())
    if va <= 1e-18:
        return float("nan"), float("inf")
    U, S, Vt = np.linalg.svd(b.T @ a)
    D = np.eye(len(S))
    D[-1, -1] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    s = float(np.sum(S * np.diag(D)) / va)
    R = U @ D @ Vt
    res = b - s * a @ R.T
    # sigma of s: the residual per point over the spread of the scaled chain (least squares)
    n, dim = a.shape
    dof = max(n * dim - (dim * (dim + 1) // 2 + 1), 1)
    sig2 = float((res ** 2).sum()) / dof
    return s, float(np.sqrt(sig2 / max(s * s * va, 1e-18)))


def scale_at(k: int, Pf: np.ndarray, ff: np.ndarray, G: np.ndarray, need_m: float, causal: bool,
             min_fixes: int = 3) -> tuple[float, float, int, int, float]:
    """(scale, relative sigma, fixes used, frames spanned, GPS travel per frame) at frame k: the
    window of fixes (frames ``ff`` sorted, positions G, the chain's positions at those frames Pf)
    grows around k (causal: fixes at frames <= k only) until they span ``need_m``; (nan, inf, 0, 0,
    nan) without ``min_fixes`` of them."""
    hi = int(np.searchsorted(ff, k, side="right"))  # fixes at frames <= k: [0, hi)
    lo_i, hi_i = hi, hi  # the window [lo_i, hi_i) of fix indices
    while True:
        grow_left, grow_right = lo_i > 0, (not causal) and hi_i < len(ff)
        if not (grow_left or grow_right):
            break
        if grow_left and (not grow_right or k - ff[lo_i - 1] <= ff[hi_i] - k):  # the nearer side first
            lo_i -= 1
        else:
            hi_i += 1
        if hi_i - lo_i >= min_fixes and np.ptp(G[lo_i:hi_i], axis=0).max() >= need_m:
            break
    m = hi_i - lo_i
    if m < min_fixes:
        return float("nan"), float("inf"), 0, 0, float("nan")
    s, r = similarity_scale(Pf[lo_i:hi_i], G[lo_i:hi_i])
    span = int(ff[hi_i - 1] - ff[lo_i]) + 1
    speed = float(np.linalg.norm(np.diff(G[lo_i:hi_i], axis=0), axis=1).sum()) / max(span - 1, 1)
    return (s, r, m, span, speed) if np.isfinite(s) and s > 0 else (float("nan"), float("inf"), 0, 0, float("nan"))


def window_scales(chain: np.ndarray, fix_frames: np.ndarray, fix_positions: np.ndarray, sigma_m: float,
                  span_sigmas: float = 5.0, causal: bool = False) -> ScaleFit:
    """The scale at every frame of a chain (N, 4, 4) (or positions (N, 3)) from fixes at
    ``fix_frames`` (M,) with positions (M, 3) of 1-sigma ``sigma_m``; frames without a window of
    their own take the nearest estimate."""
    P = chain[:, :3, 3] if chain.ndim == 3 else np.asarray(chain, np.float64)
    n = len(P)
    ff = np.asarray(fix_frames, int)
    order = np.argsort(ff, kind="stable")
    ff, G = ff[order], np.asarray(fix_positions, np.float64)[order]
    scale, rel, cnt, span = np.full(n, np.nan), np.full(n, np.inf), np.zeros(n, int), np.ones(n, int)
    speed = np.zeros(n)
    Pf = P[ff]  # the chain at the fixes (one gather, not one per frame)
    for k in range(n):
        scale[k], rel[k], cnt[k], span[k], speed[k] = scale_at(k, Pf, ff, G, span_sigmas * sigma_m, causal)
    good = np.flatnonzero(np.isfinite(scale))
    if len(good) and len(good) < n:
        near = good[np.clip(np.searchsorted(good, np.arange(n)), 0, len(good) - 1)]
        miss = ~np.isfinite(scale)
        scale[miss], rel[miss], span[miss], speed[miss] = scale[near[miss]], rel[near[miss]], span[near[miss]], speed[near[miss]]
    return ScaleFit(scale, rel, cnt, np.maximum(span, 1), np.nan_to_num(speed))


class OnlineScale:
    """The causal scale of a session's scale-free chain from its own GPS fixes: ``step`` takes the
    raw step of frame k (and its fix, if any) and returns it in metres with its information, or
    None while no window of fixes spans ``span_sigmas`` x sigma yet (the scale is unknown: the
    caller treats the step as a gap).

    A causal window is centred half its length in the past: the scale it gives for now is off by
    how far the chain's scale moves over that lag. That is measured as it happens: the rms change
    of log(scale) from one fix's window to the next over the last two windows' worth of fixes,
    times sqrt(the fixes in half a window), is the
    step's relative scale sigma when larger than the fit's own (the town's mono chain at 256x192
    loses three quarters of its scale over two frames at a restart: the fit's residual cannot see
    that, its successors can)."""

    def __init__(self, sigma_m: float, gps: dict | None = None, span_sigmas: float = 5.0) -> None:
        self.need, self.sigma = span_sigmas * sigma_m, sigma_m
        self.gps = dict(gps or {})  # frame -> GpsFix (map-frame position), the session's own
        self.T = np.eye(4)  # the raw chain's pose at the latest frame
        # the frames with a fix, their fixes, and the raw chain's positions there: the first n rows
        # of arrays grown by doubling (a fit reads them all; restacking lists made each fix O(fixes))
        self.n = 0
        self._ff, self._G, self._Pf = np.zeros(16, int), np.zeros((16, 3)), np.zeros((16, 3))
        self.scale = float("nan")
        self.rel = float("inf")
        self.span, self.speed = 1, 0.0
        self.changes: list[float] = []  # log(scale) changes between consecutive fits
        if 0 in self.gps:  # frame 0 has no step (the chain starts there)
            self.add_fix(0, self.gps[0].position)

    ff = property(lambda self: self._ff[:self.n], doc="(n,) frames with a fix, in order")
    G = property(lambda self: self._G[:self.n], doc="(n, 3) their fixes")
    Pf = property(lambda self: self._Pf[:self.n], doc="(n, 3) the raw chain's positions there")

    def add_fix(self, k: int, position: np.ndarray) -> None:
        """The fix of frame k, the latest frame the chain has reached."""
        if self.n == len(self._ff):
            self._ff, self._G, self._Pf = (np.concatenate([a, np.zeros_like(a)]) for a in (self._ff, self._G, self._Pf))
        self._ff[self.n], self._G[self.n], self._Pf[self.n] = int(k), np.asarray(position, np.float64), self.T[:3, 3]
        self.n += 1

    @staticmethod
    def for_session(cfg, gps: dict | None) -> "OnlineScale | None":
        """The scale of a session whose source is scale-free (``odometry_run.scale_free``) and that
        has its own fixes; None otherwise (a metric source; or mono without GPS, which stays in
        its own units: the map's place constraints do not carry a scale into it yet)."""
        from slam.odometry_run import scale_free

        o = cfg.slam.odometry
        if not gps or not scale_free(o.source, o.params):
            return None
        return OnlineScale(cfg.slam.backend.gps_sigma_m, gps)

    def step(self, k: int, T: np.ndarray, info: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        self.T = self.T @ T
        if k in self.gps:
            self.add_fix(k, self.gps[k].position)
            s, r, m, span, speed = scale_at(k, self.Pf, self.ff, self.G, self.need, True)
            if np.isfinite(s):
                if np.isfinite(self.scale):
                    self.changes.append(float(np.log(s / self.scale)))
                recent = self.changes[-2 * m:]  # the last two windows' worth: the drift here, not the traversal's
                if len(recent) >= 3:
                    r = max(r, float(np.sqrt(np.mean(np.square(recent)) * max(m / 2.0, 1.0))))
                self.scale, self.rel, self.span, self.speed = s, r, span, speed
        if not np.isfinite(self.scale):
            return None
        out = scaled_step(T, info, self.scale, self.rel, shared_steps=self.span, speed=self.speed)
        # a step longer than 5x the fixes' travel per frame (and than their sigma) is not one the
        # vehicle made (a fit over a chain that hardly moved: the town's rain once gave 10^8 m): a gap
        if np.linalg.norm(out[0][:3, 3]) > max(5.0 * self.speed, self.sigma):
            return None
        return out


def scaled_step(T: np.ndarray, info: np.ndarray, s: float, rel_sigma: float, min_rel_sigma: float = 0.1,
                shared_steps: int = 1, speed: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A step (4, 4) in chain units and its (6, 6) information ((rx..tz) order) in metres:
    translation x s; information transformed (t' = s t) and widened by the scale's sigma along the
    step. The ``shared_steps`` steps of one fit window share its error: n steps with one error e
    drift n e, independent ones sqrt(n) e, so each step's scale sigma is widened by sqrt(n) (the
    chain over the window then drifts as far as the one shared error would). The length the sigma
    is relative to is at least ``speed`` (the fixes' travel per frame): a scale gone wrong low
    must not make its own steps sure of standing still. A zero information (a failed step) stays
    zero: its consumer supplies the gap's own."""
    out = np.asarray(T, np.float64).copy()
    out[:3, 3] *= s
    info = np.asarray(info, np.float64)
    if not np.any(info):
        return out, info
    S = np.diag([1.0, 1.0, 1.0, 1.0 / s, 1.0 / s, 1.0 / s])
    inf_m = S @ info @ S
    w, V = np.linalg.eigh(0.5 * (inf_m + inf_m.T))
    cov = (V / np.maximum(w, 1e-12)) @ V.T  # a direction the step does not observe: ~infinite variance
    t = out[:3, 3]
    n = float(np.linalg.norm(t))
    rel = max(rel_sigma if np.isfinite(rel_sigma) else 1.0, min_rel_sigma) * np.sqrt(max(int(shared_steps), 1))
    along = rel * max(n, float(speed) if np.isfinite(speed) else 0.0)
    # along the step only: its direction is still measured (a step of no length: every way)
    cov[3:, 3:] += along ** 2 * (np.outer(t, t) / n ** 2 if n > 1e-12 else np.eye(3))
    return out, np.linalg.inv(0.5 * (cov + cov.T))
