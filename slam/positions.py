"""Position input modes for place recognizers: ``gt``, ``gps:SIGMA``, ``odometry``, ``odometry:map``,
``none``.

- ``gt``: the query's own ground-truth / GPS positions (the DeepSeqSLAM paper's setting). On
  Nordland one frame is ~240 m of track, so this names the place by itself: never a default.
- ``gps:SIGMA``: gt + isotropic Gaussian noise of SIGMA metres per axis (seeded).
- ``odometry``: what wheel odometry gives: the dead-reckoned path from the traversal's start with
  a per-traversal scale error, per-step distance noise and a drifting heading (gyro bias + noise),
  in an arbitrary odometry frame. Recognizers use it only relative to each window (frame
  ``relative``): step lengths and curvature, never absolute position. In the SLAM pipeline pass
  the frontend's map-frame estimate as ``odometry_xy`` instead of simulating it.
- ``odometry:map``: the same odometry, plus the map frame once relocalized: a route filter
  (``loop_closure.route_filter``) carries the query along the reference route by the odometry's
  distances between recognizer matches. Evaluation (``slam vpr``, the benchmarks) only: the
  SLAM pipeline's backend is its own map-frame tracker.
- ``none``: no position input.

Normalisation is the recognizer's job (``loop_closure.deepseqslam.windows``): absolute positions are
min-max scaled to [-1, 1] with the reference's extent as in the paper, times ``position_scale``
(default 1; the public code's 1000 is available); relative windows are divided by 1 km. Positions
here are metres, (N, 2) east/north.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam.datasets.base import Dataset
from slam.errors import ConfigError, DatasetError

MODES = ("gt", "gps", "odometry", "none")


@dataclass(frozen=True)
class OdometryNoise:
    """Simulated wheel odometry errors: scale_sigma (fraction, one draw per traversal), step_sigma
    (fraction of each step), step_sigma_m (metres per step), heading_bias_deg (deg per km, one draw
    per traversal) and heading_sigma_deg (deg per step, random walk)."""

    scale_sigma: float = 0.02
    step_sigma: float = 0.02
    step_sigma_m: float = 1.0
    heading_bias_deg: float = 0.5
    heading_sigma_deg: float = 0.5


@dataclass(frozen=True)
class PositionInput:
    """positions: (N, 2) float64 metres or None; frame: ``absolute`` | ``relative`` | None (how a
    recognizer must use them); mode: the parsed mode; sigma: GPS noise (m) for ``gps``."""

    mode: str
    positions: np.ndarray | None
    frame: str | None
    sigma: float = 0.0
    route: bool = False  # odometry:map: also filter along the reference route (loop_closure.route_filter)

    @property
    def label(self) -> str:
        if self.mode == "gps":
            return f"gps:{self.sigma:g}"
        return "odometry:map" if self.route else self.mode


def parse_mode(mode: str) -> tuple[str, float]:
    """``gps:20`` -> ("gps", 20.0); ``gt`` -> ("gt", 0.0). Bad modes are ConfigErrors."""
    name, _, arg = str(mode).partition(":")
    if name not in MODES:
        raise ConfigError(f"positions: unknown mode {mode!r}; use gt, gps:SIGMA, odometry, odometry:map or none")
    if name == "gps":
        try:
            sigma = float(arg)
        except ValueError:
            raise ConfigError(f"positions: {mode!r}: give the noise in metres, e.g. gps:20") from None
        if sigma < 0:
            raise ConfigError(f"positions: {mode!r}: SIGMA must be >= 0")
        return name, sigma
    if name == "odometry" and arg == "map":
        return name, 0.0
    if arg:
        hint = " (odometry takes only ':map')" if name == "odometry" else ""
        raise ConfigError(f"positions: mode {name!r} takes no argument (got {mode!r}){hint}")
    return name, 0.0


def uses_route(mode: str) -> bool:
    """True for ``odometry:map`` (odometry + the route filter in the map frame)."""
    name, _ = parse_mode(mode)
    return name == "odometry" and str(mode).partition(":")[2] == "map"


def dataset_xy(dataset: Dataset) -> np.ndarray:
    """(N, 2) ground-truth east/north of each frame: dataset.gt, else each frame's GPS fix."""
    if dataset.gt is not None and len(dataset.gt) == len(dataset):
        return dataset.gt.positions[:, :2].astype(np.float64)
    fixes = dataset.gps_track()
    if len(fixes) != len(dataset):
        raise DatasetError(f"{dataset.name}: positions need gt poses or one GPS fix per frame "
                           f"({len(fixes)} fixes for {len(dataset)} frames)")
    return np.array([f.position[:2] for f in fixes], dtype=np.float64)


def simulate_odometry(xy: np.ndarray, noise: OdometryNoise = OdometryNoise(), seed: int = 0) -> np.ndarray:
    """Dead-reckon (N, 2) true positions as drifting wheel odometry would: (N, 2) in an odometry
    frame that starts at (0, 0) heading +x. Only the relative motion of ``xy`` enters."""
    rng = np.random.default_rng(seed)
    step = np.diff(np.asarray(xy, dtype=np.float64), axis=0)
    dist = np.linalg.norm(step, axis=1)
    moving = dist > 1e-6
    yaw = np.arctan2(step[:, 1], step[:, 0])
    # Heading change between consecutive moving steps (stops keep the heading).
    last = np.maximum.accumulate(np.where(moving, np.arange(len(step)), 0))
    yaw = yaw[np.where(moving[last], last, int(np.argmax(moving)) if moving.any() else 0)]
    dyaw = np.angle(np.exp(1j * np.diff(yaw, prepend=yaw[:1] if len(yaw) else yaw)))
    scale = 1.0 + rng.normal(0, noise.scale_sigma)
    d = dist * scale * (1 + rng.normal(0, noise.step_sigma, len(dist))) + rng.normal(0, noise.step_sigma_m, len(dist)) * moving
    d = np.maximum(d, 0.0)
    bias = np.radians(rng.normal(0, noise.heading_bias_deg)) / 1000.0  # rad per metre
    dh = dyaw + bias * d + np.radians(rng.normal(0, noise.heading_sigma_deg, len(dist))) * moving
    h = np.cumsum(dh)
    out = np.zeros((len(xy), 2))
    out[1:] = np.cumsum(np.stack([d * np.cos(h), d * np.sin(h)], axis=1), axis=0)
    return out


def make_positions(mode: str, dataset: Dataset | None = None, *, xy: np.ndarray | None = None,
                   seed: int = 0, odometry_noise: OdometryNoise = OdometryNoise(),
                   odometry_xy: np.ndarray | None = None) -> PositionInput:
    """The position input of a traversal in ``mode``.

    dataset: gives the ground-truth xy (``dataset_xy``) unless ``xy`` (N, 2) is passed;
    seed: GPS / odometry noise seed (use different seeds for reference and query traversals);
    odometry_xy: (N, 2) an odometry estimate to use as is (e.g. the pipeline's) in ``odometry``.
    """
    name, sigma = parse_mode(mode)
    route = uses_route(mode)
    if name == "none":
        return PositionInput("none", None, None)
    if name == "odometry" and odometry_xy is not None:
        return PositionInput("odometry", np.asarray(odometry_xy, dtype=np.float64).reshape(-1, 2), "relative",
                             route=route)
    if xy is None:
        if dataset is None:
            raise ValueError(f"make_positions({mode!r}): give a dataset or xy")
        xy = dataset_xy(dataset)
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if name == "gt":
        return PositionInput("gt", xy.copy(), "absolute")
    if name == "gps":
        rng = np.random.default_rng(seed)
        return PositionInput("gps", xy + rng.normal(0, sigma, xy.shape), "absolute", sigma)
    return PositionInput("odometry", simulate_odometry(xy, odometry_noise, seed), "relative", route=route)
