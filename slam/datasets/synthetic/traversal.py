"""Traversals of the route: per condition a start point, lane offset and speed profile, sampled at
a fixed frame rate into ground-truth poses of the left camera, plus a noisy 1 Hz GPS track."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam.datasets.synthetic.world import World

CONDITIONS = ("day", "night", "snow", "rain")
FPS = 4.0  # camera frame rate (Hz)
GPS_RATE = 1.0  # Hz
CAM_HEIGHT = 1.65  # m above the road
LANE_CENTRE = 2.25  # right-hand traffic: lane centre right of the road centre line (m)
V_NOMINAL = 12.0  # m/s (~43 km/h; 3 m between frames on the straights)
A_LATERAL = 2.5  # m/s^2: slows the car to ~5 m/s in the 12 m corners
A_LONG = 2.0  # m/s^2 when pulling away from rest
GPS_WHITE, GPS_BIAS, GPS_TAU = 1.5, 1.5, 30.0  # m, m, s
GPS_SIGMA = np.array([2.1, 2.1, 3.5])  # reported 1-sigma (m), ~sqrt(white^2 + bias^2)


@dataclass
class TraversalPath:
    """Frame timestamps (N,), ground-truth T_world_leftcam (N, 4, 4), arc length s (N,) along the
    route, lane offset (N,) (m right of the centre line) and heading yaw (N,) (rad)."""

    timestamps: np.ndarray
    poses: np.ndarray
    s: np.ndarray
    offset: np.ndarray
    yaw: np.ndarray


def condition_id(condition: str) -> int:
    return CONDITIONS.index(condition)


def level_camera_pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """T_world_cam for a level camera looking along yaw (OpenCV axes: x right, y down, z forward)."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, 0] = [s, -c, 0.0]
    T[:3, 1] = [0.0, 0.0, -1.0]
    T[:3, 2] = [c, s, 0.0]
    T[:3, 3] = [x, y, z]
    return T


def _route_at(world: World, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre-line positions (N, 2) and unit tangents (N, 2) at arc lengths s."""
    rs, rp = world.route_s, world.route
    p = np.stack([np.interp(s, rs, rp[:, 0]), np.interp(s, rs, rp[:, 1])], axis=1)
    a = np.stack([np.interp(s + 2.0, rs, rp[:, 0]), np.interp(s + 2.0, rs, rp[:, 1])], axis=1)
    b = np.stack([np.interp(s - 2.0, rs, rp[:, 0]), np.interp(s - 2.0, rs, rp[:, 1])], axis=1)
    d = a - b
    return p, d / np.linalg.norm(d, axis=1, keepdims=True)


def make_path(world: World, condition: str, length: float | None = None, frames: int | None = None) -> TraversalPath:
    """Drive the route once for ``condition``; ``length`` (m) and ``frames`` cut it short."""
    rng = np.random.default_rng([world.seed, 10, condition_id(condition)])
    s0 = 0.0 if condition == "day" else float(rng.uniform(6.0, 30.0))
    s_end = world.route_length - 8.0
    if length is not None:
        s_end = min(s_end, s0 + float(length))
    # Curvature of the route -> speed limit in corners, smoothed so the car brakes before them.
    ss = np.arange(0.0, world.route_length, 1.0)
    _, tan = _route_at(world, ss)
    heading = np.unwrap(np.arctan2(tan[:, 1], tan[:, 0]))
    kappa = np.abs(np.gradient(heading, ss))
    vmax = np.sqrt(A_LATERAL / np.maximum(kappa, 1e-6))
    vmax = np.minimum.reduce([np.roll(vmax, k) for k in range(-15, 16)])  # brake 15 m ahead
    scale = 1.0 if condition == "day" else rng.uniform(0.9, 1.1)
    ph = rng.uniform(0, 2 * np.pi, 3)
    v_of_s = lambda s: np.minimum(  # noqa: E731
        V_NOMINAL * scale * (1 + 0.08 * np.sin(s / 97.0 + ph[0])), np.interp(s, ss, vmax))
    dt = 1.0 / FPS
    # The car starts from rest (as recorded drives do; constant-velocity trackers rely on it).
    s_list, v = [s0], 0.0
    while s_list[-1] < s_end and (frames is None or len(s_list) < frames):
        v = min(float(v_of_s(s_list[-1])), v + A_LONG * dt)
        s_list.append(s_list[-1] + v * dt)
    if s_list[-1] > s_end and len(s_list) > 1:
        s_list.pop()
    s = np.array(s_list)
    amp = rng.uniform(0.3, 0.55, 2)
    offset = LANE_CENTRE + amp[0] * np.sin(s / 61.0 + ph[1]) + amp[1] * np.sin(s / 23.0 + ph[2])
    p, tan = _route_at(world, s)
    right = np.stack([tan[:, 1], -tan[:, 0]], axis=1)
    xy = p + offset[:, None] * right
    doff = np.gradient(offset, s) if len(s) > 1 else np.zeros_like(s)
    yaw = np.arctan2(tan[:, 1], tan[:, 0]) - np.arctan(doff)
    z = CAM_HEIGHT + 0.01 * np.sin(s * 1.7 + ph[0])
    poses = np.stack([level_camera_pose(x, y, zz, a) for (x, y), zz, a in zip(xy, z, yaw)])
    return TraversalPath(np.arange(len(s)) * dt, poses, s, offset, yaw)


@dataclass
class GpsTrack:
    """Fixes at GPS_RATE: frame indices (G,), positions (G, 3) world ENU metres (noisy)."""

    frame: np.ndarray
    position: np.ndarray


def make_gps(world: World, condition: str, path: TraversalPath) -> GpsTrack:
    rng = np.random.default_rng([world.seed, 11, condition_id(condition)])
    step = int(round(FPS / GPS_RATE))
    idx = np.arange(0, len(path.timestamps), step)
    alpha = np.exp(-1.0 / (GPS_RATE * GPS_TAU))
    bias = np.zeros((len(idx), 3))
    b = rng.normal(0, GPS_BIAS, 3)
    for k in range(len(idx)):
        b = alpha * b + np.sqrt(1 - alpha**2) * rng.normal(0, GPS_BIAS, 3)
        bias[k] = b
    white = rng.normal(0, GPS_WHITE, (len(idx), 3)) * [1, 1, 2]
    return GpsTrack(idx, path.poses[idx, :3, 3] + bias + white)
