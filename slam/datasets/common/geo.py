"""Time and place helpers: poses interpolated to image times, WGS84 latitude/longitude to local ENU."""

from __future__ import annotations

import numpy as np

from slam.geometry import Trajectory


def poses_at(traj: Trajectory, t_query: np.ndarray, max_gap: float) -> list[np.ndarray | None]:
    """Poses at ``t_query`` (s): exact samples, else interpolated between the two bracketing samples
    (geodesic rotation, linear translation: what slam.geometry.interpolate does, vectorised for
    long INS / ground-truth logs) when they are at most ``max_gap`` apart; None outside or across gaps."""
    from scipy.spatial.transform import Rotation

    t = traj.timestamps
    q = np.asarray(t_query, dtype=np.float64)
    out: list[np.ndarray | None] = [None] * len(q)
    if len(t) == 0 or len(q) == 0:
        return out
    j = np.searchsorted(t, q)
    exact = (j < len(t)) & (t[np.minimum(j, len(t) - 1)] == q)
    inner = ~exact & (j > 0) & (j < len(t))
    jj = np.where(inner, j, 1)
    inner &= (t[np.minimum(jj, len(t) - 1)] - t[jj - 1]) <= max_gap
    for k in np.nonzero(exact)[0]:
        out[k] = traj.poses[j[k]].copy()
    idx = np.nonzero(inner)[0]
    if len(idx):
        lo, hi = j[idx] - 1, j[idx]
        a = (q[idx] - t[lo]) / (t[hi] - t[lo])
        P0, P1 = traj.poses[lo], traj.poses[hi]
        R0 = Rotation.from_matrix(P0[:, :3, :3])
        rel = (R0.inv() * Rotation.from_matrix(P1[:, :3, :3])).as_rotvec()
        R = (R0 * Rotation.from_rotvec(rel * a[:, None])).as_matrix()
        T = np.tile(np.eye(4), (len(idx), 1, 1))
        T[:, :3, :3] = R
        T[:, :3, 3] = (1 - a)[:, None] * P0[:, :3, 3] + a[:, None] * P1[:, :3, 3]
        for k, Tk in zip(idx, T):
            out[k] = Tk
    return out


# WGS84, for GPS fixes given as latitude / longitude.
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


def latlon_to_enu(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray,
                  origin: tuple[float, float, float]) -> np.ndarray:
    """(N, 3) east, north, up metres of WGS84 points in the tangent frame at ``origin`` (lat, lon, alt),
    through ECEF (exact, no small-area approximation)."""
    def ecef(lat, lon, alt):
        lat, lon = np.radians(lat), np.radians(lon)
        n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * np.sin(lat) ** 2)
        return np.stack([(n + alt) * np.cos(lat) * np.cos(lon), (n + alt) * np.cos(lat) * np.sin(lon),
                         (n * (1.0 - _WGS84_E2) + alt) * np.sin(lat)], axis=-1)

    p = ecef(np.asarray(lat_deg, float), np.asarray(lon_deg, float), np.asarray(alt_m, float))
    o = ecef(np.array(origin[0], float), np.array(origin[1], float), np.array(origin[2], float))
    la, lo = np.radians(origin[0]), np.radians(origin[1])
    R = np.array([[-np.sin(lo), np.cos(lo), 0.0],
                  [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
                  [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)]])
    return (p - o) @ R.T

