"""GPS/INS as odometry and as absolute position fixes (e.g. ``--odometry gps`` on Nordland).

The track (``track_timestamps`` (N,), ``track_positions`` (N, 3) local ENU metres) is
interpolated at each frame's time. The body pose is  T_world_body = [Rz(yaw) | p]  with the
heading from the track direction (x forward, z up; roll and pitch unobserved, taken as 0). Steps
are relative motions of these poses. Information model (position-level): the relative
translation has  sigma = sqrt(2) * sigma_fix  per axis (difference of two fixes); yaw has
sigma = sqrt(2) * sigma_fix / distance travelled over the heading baseline; roll and pitch get
``tilt_sigma_deg``. While the vehicle stands (moved less than ``min_heading_distance_m``) the last
heading is kept. ``fix(t)`` / ``fixes`` give the absolute fixes for the backend.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from frontend.base import OdometryStep, StereoRig
from frontend.geometry_utils import inverse_pose


@dataclass
class PositionFix:
    """An absolute position measurement: position (3,) local metres, sigma (3,) metres."""

    timestamp: float
    position: np.ndarray
    sigma: np.ndarray


class GpsOdometry:
    """Params: track_timestamps, track_positions, sigma (m: scalar, (3,) or (N, 3); default 3.0),
    max_gap_s (5.0), min_heading_distance_m (1.0), tilt_sigma_deg (5.0)."""

    name = "gps"

    def __init__(self, rig: StereoRig | None = None, track_timestamps: np.ndarray | None = None,
                 track_positions: np.ndarray | None = None, sigma: float | np.ndarray = 3.0, max_gap_s: float = 5.0,
                 min_heading_distance_m: float = 1.0, tilt_sigma_deg: float = 5.0) -> None:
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
        self.tilt_sigma = np.radians(tilt_sigma_deg)
        self.reset()

    def reset(self) -> None:
        self._prev: tuple[np.ndarray, float] | None = None  # (position, yaw)
        self._anchor: np.ndarray | None = None  # position where the heading was last measured
        self._started = False

    @property
    def fixes(self) -> list[PositionFix]:
        return [PositionFix(float(t), p.copy(), s.copy()) for t, p, s in zip(self.t, self.p, self.sigma)]

    def fix(self, t: float) -> PositionFix | None:
        """The interpolated fix at ``t``; None outside the track or inside a gap > max_gap_s."""
        if t < self.t[0] - 1e-6 or t > self.t[-1] + 1e-6:
            return None
        j = int(np.clip(np.searchsorted(self.t, t), 1, len(self.t) - 1))
        dt = self.t[j] - self.t[j - 1]
        if dt > self.max_gap_s and min(t - self.t[j - 1], self.t[j] - t) > 1e-6:
            return None
        a = float(np.clip((t - self.t[j - 1]) / dt, 0.0, 1.0))
        return PositionFix(t, (1 - a) * self.p[j - 1] + a * self.p[j], np.maximum(self.sigma[j - 1], self.sigma[j]))

    def _heading(self, pos: np.ndarray, yaw: float | None) -> tuple[float | None, float | None]:
        """(yaw, baseline) from the displacement since the heading anchor; keeps ``yaw`` when standing."""
        if self._anchor is None:
            self._anchor = pos
            return yaw, None
        d = pos[:2] - self._anchor[:2]
        dist = float(np.hypot(*d))
        if dist < self.min_heading_distance_m:
            return yaw, None
        self._anchor = pos
        return float(np.arctan2(d[1], d[0])), dist

    @staticmethod
    def _pose(pos: np.ndarray, yaw: float) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = pos
        return T

    def step(self, timestamp: float, images: Mapping[str, np.ndarray] | None = None, points: np.ndarray | None = None) -> OdometryStep:
        f = self.fix(timestamp)
        if f is None:
            self._prev, self._anchor = None, None
            return OdometryStep.failed(np.eye(4), f"no GPS fix at t={timestamp:.3f} s")
        if self._prev is None:
            first = not self._started
            self._started = True
            self._anchor = f.position
            # Heading of the first frame: look ahead along the track (the track is known offline).
            ahead = self.fix(min(timestamp + 2.0, self.t[-1]))
            d = (ahead.position - f.position)[:2] if ahead is not None else np.zeros(2)
            self._prev = (f.position, float(np.arctan2(d[1], d[0])) if np.hypot(*d) > 1e-6 else 0.0)
            if first:
                return OdometryStep(np.eye(4), np.zeros((6, 6)), True, 0, True, "first fix")
            return OdometryStep.failed(np.eye(4), "GPS resumed after a gap")
        p0, yaw0 = self._prev
        yaw, baseline = self._heading(f.position, yaw0)
        yaw = yaw0 if yaw is None else yaw
        rel = inverse_pose(self._pose(p0, yaw0)) @ self._pose(f.position, yaw)
        self._prev = (f.position, yaw)
        # Translation in the previous body frame: cov = R0^T diag(2 sigma^2) R0.
        R0 = self._pose(p0, yaw0)[:3, :3]
        cov_t = R0.T @ np.diag(2.0 * f.sigma**2) @ R0
        yaw_sigma = np.sqrt(2.0) * float(np.hypot(*f.sigma[:2])) / baseline if baseline else np.pi  # standing: unknown
        info = np.zeros((6, 6))
        info[:3, :3] = np.diag([1 / self.tilt_sigma**2, 1 / self.tilt_sigma**2, 1 / min(yaw_sigma, np.pi) ** 2])
        info[3:, 3:] = np.linalg.inv(cov_t)
        return OdometryStep(rel, info, True, 0, False, "" if baseline else "heading held (standing)")
