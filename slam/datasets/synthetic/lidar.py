"""A spinning LiDAR co-located with the left camera (no extrinsic: the points are returned in the
left camera frame). The same column ray caster as the cameras, with 360 deg of azimuths and a
fan of beam elevations; no texture lookups, so it costs a few ms.

The beam pattern is dithered per scan (``dither``: elevation jitter per beam, random azimuth
phase), as a real spinning LiDAR's firing is not locked to the vehicle's motion and its beams
meet a real road at varying ranges. Without it every scan samples the perfectly flat synthetic
road at the same rings, and ICP (kiss-icp) locks onto zero motion. The hits stay exact.
"""

from __future__ import annotations

import numpy as np

from slam.datasets.synthetic.render import cast_columns, resolve_rows
from slam.datasets.synthetic.world import World

N_AZIMUTH = 720  # 0.5 deg
ELEVATIONS_DEG = np.linspace(-25.0, 12.0, 32)  # 32 beams, like an HDL-32
MAX_RANGE = 80.0


DITHER_DEG = 0.3


def lidar_scan(world: World, T_world_cam: np.ndarray, n_azimuth: int = N_AZIMUTH,
               elevations_deg: np.ndarray = ELEVATIONS_DEG, max_range: float = MAX_RANGE,
               rng: np.random.Generator | None = None) -> np.ndarray:
    """(N, 3) float64 hit points in the camera frame (OpenCV axes), returns beyond range dropped.
    rng: dithers the beam pattern (see the module docstring); None = the nominal pattern."""
    origin = T_world_cam[:3, 3]
    elevations_deg = np.asarray(elevations_deg, dtype=np.float64)
    phase = 0.0
    if rng is not None:
        elevations_deg = elevations_deg + rng.uniform(-DITHER_DEG, DITHER_DEG, len(elevations_deg))
        phase = rng.uniform(0.0, 1.0)
    az = (np.arange(n_azimuth) + phase) * (2 * np.pi / n_azimuth)
    dirs = np.stack([np.cos(az), np.sin(az)], axis=1)  # unit: t is the horizontal range
    slopes = np.tan(np.radians(np.asarray(elevations_deg, dtype=np.float64)))
    h0 = float(origin[2])
    hits = cast_columns(world, origin, dirs, max_range)
    k, hit = resolve_rows(hits, slopes, h0)
    cols = np.broadcast_to(np.arange(n_azimuth), k.shape)
    t_obj = hits.t[cols, k]
    with np.errstate(divide="ignore"):
        t_gnd = np.where(slopes < 0, -h0 / slopes, np.inf)[:, None] * np.ones((1, n_azimuth))
    t = np.where(hit, t_obj, t_gnd)
    rng3 = t * np.sqrt(1 + slopes[:, None] ** 2)
    ok = np.isfinite(t) & (rng3 < max_range)
    tt, ss, dd = t[ok], np.broadcast_to(slopes[:, None], t.shape)[ok], np.broadcast_to(dirs[None], t.shape + (2,))[ok]
    pw = np.stack([origin[0] + tt * dd[:, 0], origin[1] + tt * dd[:, 1], h0 + ss * tt], axis=1)
    R, p = T_world_cam[:3, :3], T_world_cam[:3, 3]
    return (pw - p) @ R  # = R^T (pw - p)
