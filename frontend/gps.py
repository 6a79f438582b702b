"""GPS/INS as odometry and as absolute position fixes (e.g. ``--odometry gps`` on Nordland).

The track (``track_timestamps`` (N,), ``track_positions`` (N, 3) local ENU metres) is
interpolated at each frame's time. The vehicle pose is  T_world_vehicle = [Rz(yaw) | p]  (x
forward, z up; roll and pitch unobserved, taken as 0) with the heading of a least-squares line
through the fixes within ``heading_window_s`` of the frame (centred: the whole track is known, as
for the interpolation). Steps are relative motions of the *sensor*: with a rig, of its left
camera, mounted looking along the direction of travel and level (OpenCV axes: x right, y down, z
forward), the frame every other source reports and the datasets' ground truth use; without a rig,
of the vehicle itself (``T_vehicle_sensor`` overrides either).

Information model (first order in the fixes' errors, each fix with its reported ``sigma``): a
frame's position is  w(t) @ fixes  (linear interpolation); a step that moves a share s of a fix
interval has  var = 2 s sigma^2  per axis (the chain of steps over a whole interval is the
difference of two fixes; frames between the same two fixes share their errors), and its yaw the
change of the fitted line's direction (the fixes both lines use cancel), on the same share rule.
Roll and pitch get ``tilt_sigma_deg``. ``fix(t)`` / ``fixes`` give the absolute fixes for the
backend: the steps carry only the differences of the fixes, the absolute half of what a GPS
measures is in the fixes themselves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from frontend.base import OdometryStep, StereoRig
from frontend.geometry_utils import inverse_pose, transform_information

# A camera on a vehicle, looking along the direction of travel and level: its OpenCV axes (x
# right, y down, z forward) in the vehicle frame (x forward, y left, z up).
T_VEHICLE_FORWARD_CAMERA = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0],
                                     [0.0, 0.0, 0.0, 1.0]])
# Floors that keep a step's information finite when two frames share all their fixes (the same
# interpolated position): far below any fix's sigma
MIN_STEP_SHARE = 1e-4
MIN_STEP_SIGMA_RAD = 5e-4


@dataclass
class PositionFix:
    """An absolute position measurement: position (3,) local metres, sigma (3,) metres."""

    timestamp: float
    position: np.ndarray
    sigma: np.ndarray


class GpsOdometry:
    """Params: track_timestamps, track_positions, sigma (m: scalar, (3,) or (N, 3); default 3.0),
    max_gap_s (5.0), heading_window_s (3.0), min_heading_distance_m (1.0), tilt_sigma_deg (5.0),
    T_vehicle_sensor ((4, 4); default: the forward-looking level camera with a rig, identity
    without).

    heading_window_s: the line is fitted to the fixes within this time of the frame (at least
    the nearest 3: a central difference where fixes are sparse, as on Nordland); a few seconds,
    the time a vehicle takes for a manoeuvre, so that a corner is not averaged away. On the
    generated town (1 Hz fixes) the heading rms against ground truth is 17-24 deg with the old
    step direction, 4.2-4.7 deg with the +-3 s line (docs/odometry.md)."""

    name = "gps"

    def __init__(self, rig: StereoRig | None = None, track_timestamps: np.ndarray | None = None,
                 track_positions: np.ndarray | None = None, sigma: float | np.ndarray = 3.0, max_gap_s: float = 5.0,
                 heading_window_s: float = 3.0, min_heading_distance_m: float = 1.0, tilt_sigma_deg: float = 5.0,
                 T_vehicle_sensor: np.ndarray | None = None) -> None:
        if track_timestamps is None or track_positions is None:
            raise ValueError("gps odometry needs track_timestamps and track_positions (N, 3)")
        t = np.asarray(track_timestamps, np.float64).ravel()
        p = np.asarray(track_positions, np.float64)
        if p.ndim != 2 or p.shape[1] not in (2, 3) or len(p) != len(t) or len(t) < 2:
            raise ValueError(f"gps: expected (N,) timestamps and (N, 3) positions, got {t.shape} and {p.shape}")
        if p.shape[1] == 2:
            p = np.column_stack([p, np.zeros(len(p))])
        order = np.argsort(t, kind="stable")
        t, p = t[order], p[order]
        keep = np.concatenate([[True], np.diff(t) > 0])  # duplicated stamps: first wins
        self.t, self.p = t[keep], p[keep]
        s = np.asarray(sigma, np.float64)
        if s.ndim == 2:
            if len(s) != len(order):
                raise ValueError(f"gps: sigma has {len(s)} rows for {len(order)} fixes")
            s = s[order][keep]
        self.sigma = np.broadcast_to(s, (len(self.t), 3)).copy()
        self.max_gap_s = max_gap_s
        self.min_heading_distance_m = min_heading_distance_m
        self.heading_window_s = float(heading_window_s)
        self.tilt_sigma = np.radians(tilt_sigma_deg)
        if T_vehicle_sensor is None:
            T_vehicle_sensor = T_VEHICLE_FORWARD_CAMERA if rig is not None else np.eye(4)
        self.T_vs = np.asarray(T_vehicle_sensor, np.float64).reshape(4, 4)
        # gap-free pieces of the track: a heading fit never spans a gap, an interval longer than
        # max_gap_s and than twice the track's own fix interval (Nordland's fixes are 10 s apart)
        dt = np.diff(self.t)
        cut = np.nonzero(dt > max(max_gap_s, 2.0 * float(np.median(dt))))[0]
        self._piece_start = np.concatenate([[0], cut + 1])
        self._piece_end = np.concatenate([cut, [len(self.t) - 1]])
        self.reset()

    def reset(self) -> None:
        # (position, yaw, interpolation weights, d yaw / d fix, timestamp) of the previous frame
        self._prev: tuple[np.ndarray, float, tuple[np.ndarray, np.ndarray], dict[int, np.ndarray], float] | None = None
        self._started = False

    @property
    def fixes(self) -> list[PositionFix]:
        return [PositionFix(float(t), p.copy(), s.copy()) for t, p, s in zip(self.t, self.p, self.sigma)]

    def fix(self, t: float) -> PositionFix | None:
        """The interpolated fix at ``t``; None outside the track or inside a gap > max_gap_s."""
        if t < self.t[0] - 1e-6 or t > self.t[-1] + 1e-6:
            return None
        j, a = self._bracket(t)
        if self.t[j] - self.t[j - 1] > self.max_gap_s and min(t - self.t[j - 1], self.t[j] - t) > 1e-6:
            return None
        return PositionFix(t, (1 - a) * self.p[j - 1] + a * self.p[j], np.maximum(self.sigma[j - 1], self.sigma[j]))

    # ------------------------------------------------------------------ track geometry
    def _bracket(self, t: float) -> tuple[int, float]:
        """(j, a): ``t`` lies a share a (0..1) of the way from fix j - 1 to fix j."""
        j = int(np.clip(np.searchsorted(self.t, t), 1, len(self.t) - 1))
        return j, float(np.clip((t - self.t[j - 1]) / (self.t[j] - self.t[j - 1]), 0.0, 1.0))

    def _weights(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(fix indices (2,), weights (2,)): the interpolated position at ``t`` is  w @ p[idx]."""
        j, a = self._bracket(t)
        return np.array([j - 1, j]), np.array([1.0 - a, a])

    def _fix_time(self, t: float) -> float:
        """``t`` in fix intervals: i + a between fix i and fix i + 1."""
        j, a = self._bracket(t)
        return j - 1 + a

    def _piece(self, j: int) -> tuple[int, int]:
        """First and last fix of the gap-free piece of the track holding fix j."""
        k = int(np.searchsorted(self._piece_end, j))
        return int(self._piece_start[k]), int(self._piece_end[k])

    def _heading(self, t: float) -> tuple[float, dict[int, np.ndarray]]:
        """(yaw, d yaw / d fix_i (2,) for each fix i it uses): the direction of a least-squares line
        through the fixes within ``heading_window_s`` of ``t`` on either side (at least
        the nearest 3 of its piece of the track), positions against time. Centred, so a steady
        turn does not bias it (a line through a circle's arc is parallel to its middle tangent);
        NaN while the line has no direction (a standing vehicle)."""
        j = int(np.clip(np.searchsorted(self.t, t), 0, len(self.t) - 1))
        lo, hi = self._piece(j)
        sel = np.arange(lo, hi + 1)
        near = sel[np.abs(self.t[sel] - t) <= self.heading_window_s + 1e-9]
        if len(near) < 3:
            near = np.sort(sel[np.argsort(np.abs(self.t[sel] - t), kind="stable")[:3]])
        if len(near) < 2:
            return float("nan"), {}
        dt = self.t[near] - self.t[near].mean()
        c = dt / float(np.sum(dt**2))  # velocity = sum_i c_i p_i (the fitted line's slope)
        v = c @ self.p[near, :2]
        speed = float(np.hypot(*v))
        if speed * (self.t[near[-1]] - self.t[near[0]]) < self.min_heading_distance_m:
            return float("nan"), {}
        normal = np.array([-v[1], v[0]]) / speed**2  # d yaw / d v
        return float(np.arctan2(v[1], v[0])), {int(i): ci * normal for i, ci in zip(near, c)}

    @staticmethod
    def _pose(pos: np.ndarray, yaw: float) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = pos
        return T

    def _in_sensor(self, T: np.ndarray, info: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A vehicle-frame step and its information as the sensor's (``T_vehicle_sensor``)."""
        T_sv = inverse_pose(self.T_vs)
        return T_sv @ T @ self.T_vs, transform_information(info, T_sv)

    def step(self, timestamp: float, images: Mapping[str, np.ndarray] | None = None, points: np.ndarray | None = None) -> OdometryStep:
        f = self.fix(timestamp)
        if f is None:
            self._prev = None
            return OdometryStep.failed(np.eye(4), f"no GPS fix at t={timestamp:.3f} s")
        w = self._weights(timestamp)
        yaw, grad = self._heading(timestamp)
        if self._prev is None:
            first = not self._started
            self._started = True
            self._prev = (f.position, 0.0 if np.isnan(yaw) else yaw, w, grad, timestamp)
            if first:
                return OdometryStep(np.eye(4), np.zeros((6, 6)), True, 0, True, "first fix")
            return OdometryStep.failed(np.eye(4), "GPS resumed after a gap")
        p0, yaw0, w0, grad0, t0 = self._prev
        held = np.isnan(yaw)
        yaw = yaw0 if held else yaw
        self._prev = (f.position, yaw, w, grad0 if held else grad, timestamp)
        rel = inverse_pose(self._pose(p0, yaw0)) @ self._pose(f.position, yaw)
        # 1. translation: the step moved a share s of a fix interval (in the fixes' time, at most 1).
        #    Steps inside one interval share the same two fixes' errors, so a chain of them over the
        #    whole interval must add up to the difference of two fixes (2 sigma^2), not less:
        #    var = 2 s sigma^2 (a frame per fix: 2 sigma^2 as before; four frames per fix: 1/4 each).
        share = float(np.clip(abs(self._fix_time(timestamp) - self._fix_time(t0)), MIN_STEP_SHARE, 1.0))
        idx = np.union1d(w0[0], w[0])
        var_world = 2.0 * share * np.max(self.sigma[idx] ** 2, axis=0)
        R0 = self._pose(p0, yaw0)[:3, :3]
        cov_t = R0.T @ np.diag(var_world) @ R0
        # 2. yaw: the change of the fitted line's direction, first order in the fixes' errors; the
        #    fixes both lines use mostly cancel. The same share rule keeps a chain of steps inside
        #    one interval as unsure as the change over the interval.
        if held:
            yaw_sigma = np.pi  # no direction: the heading is unknown
        else:
            z = np.zeros(2)
            var = sum(float(np.sum((grad.get(i, z) - grad0.get(i, z)) ** 2 * self.sigma[i, :2] ** 2))
                      for i in set(grad) | set(grad0))
            yaw_sigma = float(np.clip(np.sqrt(var / share), MIN_STEP_SIGMA_RAD, np.pi))
        info = np.zeros((6, 6))
        info[:3, :3] = np.diag([1 / self.tilt_sigma**2, 1 / self.tilt_sigma**2, 1 / yaw_sigma**2])
        info[3:, 3:] = np.linalg.inv(cov_t)
        T, info = self._in_sensor(rel, info)
        return OdometryStep(T, info, True, 0, False, "heading held (standing)" if held else "")
