"""Windows of ds frames and the position features fed to the network (pure numpy).

Position frames:
- ``absolute`` (GPS-like, modes ``gt`` / ``gps:SIGMA``): min-max scaled to [-1, 1] with the
  reference's extent (as in the paper), then multiplied by ``scale`` (the public code multiplies
  by 1000; on a 700 km route [-1, 1] puts one place at ~1e-3, which a default-initialised LSTM
  barely sees at any scale: ``train.position_ridges`` gives it position-resolving units).
- ``relative`` (odometry): each window is re-expressed relative to its first frame and rotated so
  that the chord first->last frame points along +x, then divided by ``scale`` metres. Only the
  window's own motion (step lengths, curvature) survives: no absolute position or heading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

POSITION_FRAMES = ("absolute", "relative")


def window_indices(n: int, ds: int, end: np.ndarray | None = None) -> np.ndarray:
    """(M, ds) int64 frame indices of the window ending at each frame (oldest first), clipped at 0."""
    end = np.arange(n) if end is None else np.asarray(end, dtype=np.int64)
    return np.clip(end[:, None] - np.arange(ds - 1, -1, -1)[None, :], 0, n - 1)


def jittered_windows(end: np.ndarray, ds: int, rng: np.random.Generator, n: int, max_skip: int = 0) -> np.ndarray:
    """Training windows with a variable stride: each step back moves 1 + U{-j..j} frames, j =
    ``max_skip`` (at least 0), so the network sees sequences at other speeds. (B, ds) int64."""
    if max_skip <= 0 or ds == 1:
        return window_indices(n, ds, end)
    steps = 1 + rng.integers(-max_skip, max_skip + 1, size=(len(end), ds - 1))
    steps = np.maximum(steps, 0)
    back = np.concatenate([np.cumsum(steps[:, ::-1], axis=1)[:, ::-1], np.zeros((len(end), 1), np.int64)], axis=1)
    return np.clip(np.asarray(end)[:, None] - back, 0, n - 1)


@dataclass
class PositionNormalizer:
    """Maps raw positions (metres) of a window to network inputs; fitted on the reference."""

    frame: str
    scale: float
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.frame not in POSITION_FRAMES:
            raise ValueError(f"position frame must be one of {POSITION_FRAMES}, got {self.frame!r}")

    def fit(self, positions: np.ndarray) -> "PositionNormalizer":
        p = np.asarray(positions, dtype=np.float64)
        self.lo, self.hi = p.min(axis=0), p.max(axis=0)
        return self

    def __call__(self, windows: np.ndarray) -> np.ndarray:
        """windows: (B, T, 2) metres -> (B, T, 2) float32 features."""
        w = np.asarray(windows, dtype=np.float64)
        if self.frame == "absolute":
            if self.lo is None or self.hi is None:
                raise RuntimeError("PositionNormalizer.fit was not called")
            span = np.maximum(self.hi - self.lo, 1e-9)
            return ((2.0 * (w - self.lo) / span - 1.0) * self.scale).astype(np.float32)
        return (relative_to_window(w) / self.scale).astype(np.float32)

    def to_json(self) -> dict:
        return {"frame": self.frame, "scale": self.scale,
                "lo": None if self.lo is None else self.lo.tolist(), "hi": None if self.hi is None else self.hi.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> "PositionNormalizer":
        return cls(d["frame"], float(d["scale"]), None if d["lo"] is None else np.array(d["lo"]),
                   None if d["hi"] is None else np.array(d["hi"]))


def relative_to_window(w: np.ndarray) -> np.ndarray:
    """(B, T, 2) -> (B, T, 2): translate to the first frame, rotate the chord onto +x. Windows
    shorter than 1 m (a standing train) keep their orientation: their values are ~0 anyway."""
    rel = w - w[:, :1]
    chord = rel[:, -1]
    ang = np.where(np.linalg.norm(chord, axis=1) > 1.0, np.arctan2(chord[:, 1], chord[:, 0]), 0.0)
    c, s = np.cos(-ang)[:, None], np.sin(-ang)[:, None]
    return np.stack([c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]], axis=-1)


def window_shapes(positions: np.ndarray, ds: int, idx: np.ndarray | None = None) -> np.ndarray:
    """(B, 2 ds) float32 metres: each window's path relative to its first frame with its chord on
    +x (``relative_to_window``), flattened; positions (N, 2); idx (B, ds) windows (default: the
    window ending at every frame). Compared between traversals by Euclidean distance, this is
    DeepSeqSLAM's motion term: odometry's shape over the window, never an absolute position."""
    p = np.asarray(positions, dtype=np.float64)
    idx = window_indices(len(p), ds) if idx is None else idx
    return relative_to_window(p[idx]).reshape(len(idx), -1).astype(np.float32)
