"""Consistency of place matches with odometry: the test that (re)localizes a lost session.

A run of W place matches (query frame k -> reference place r_k) is consistent when one rigid
motion T_map_session maps the odometry positions of the query frames onto the map positions of
their places (rms residual below a threshold). That motion is also the first estimate of the
session's anchor. Rotation: the query body is assumed roughly aligned with the reference body at
the same place (same vehicle, same lane direction), which fixes the up axis; the in-plane rotation
and the translation come from a 2-D Umeyama fit in the map's ground plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam.geometry import rotation_angle
from slam.pipeline.adapters import body_up
from slam.pipeline.track import State


@dataclass(frozen=True)
class AnchorFit:
    """T_map_session (4, 4) and the rms residual (m) of the fit over ``n`` matches; residuals_m
    (n,): each match's in-plane residual (m)."""

    T_map_session: np.ndarray
    rms_m: float
    n: int
    span_m: float
    residuals_m: np.ndarray


def plane_rotation(R2: np.ndarray, axes: tuple[int, int]) -> np.ndarray:
    """(3, 3) rotation acting as the 2-D rotation R2 in the plane of ``axes`` (identity on the third)."""
    R = np.eye(3)
    R[np.ix_(list(axes), list(axes))] = R2
    return R


def fit_anchor(local_poses: np.ndarray, ref_poses: np.ndarray, axes: tuple[int, int]) -> AnchorFit:
    """Fit T_map_session from matched pairs.

    local_poses: (W, 4, 4) query poses in the session frame (odometry chain), oldest first;
    ref_poses: (W, 4, 4) map poses of the matched reference places.
    """
    from evo.core.geometry import umeyama_alignment

    W = len(local_poses)
    # 1. rotation guess from the newest pair: the bodies are aligned at the same place
    R0 = ref_poses[-1, :3, :3] @ local_poses[-1, :3, :3].T
    p = (R0 @ local_poses[:, :3, 3].T).T  # (W, 3) session positions, rotated
    q = ref_poses[:, :3, 3]
    a, b = axes
    src, dst = p[:, [a, b]].T, q[:, [a, b]].T
    span = float(np.linalg.norm(np.ptp(src, axis=1)))
    # 2. in-plane rotation + translation (2-D Umeyama; needs a path that is not a single point)
    from evo.core.geometry import GeometryException

    R2, t2 = np.eye(2), (dst - src).mean(axis=1)
    if W >= 2 and span > 1e-6:
        try:
            R2, t2, _ = umeyama_alignment(src, dst, False)
        except GeometryException:  # a straight path: keep the body-alignment rotation R0
            pass
    R = plane_rotation(R2, axes) @ R0
    third = 3 - a - b
    t = np.zeros(3)
    t[[a, b]] = t2
    t[third] = float(np.mean(q[:, third] - (plane_rotation(R2, axes) @ p.T).T[:, third]))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    pred = (T[:3, :3] @ local_poses[:, :3, 3].T).T + T[:3, 3]
    res = np.linalg.norm(pred[:, [a, b]] - q[:, [a, b]], axis=1)
    return AnchorFit(T, float(np.sqrt(np.mean(res ** 2))), W, span, res)


def consistent_anchor(local_poses: np.ndarray, ref_poses: np.ndarray, axes: tuple[int, int], window: int,
                      rms_m: float, min_span_m: float = 2.0) -> AnchorFit | None:
    """The anchor of the largest self-consistent subset of W >= ``window`` matches, or None.

    local_poses / ref_poses: (M, 4, 4) as in ``fit_anchor``. The worst-fitting match is dropped
    until the rms residual is at most ``rms_m``; consistent when at least ``window`` matches remain
    and they span ``min_span_m`` (a standing vehicle's matches say nothing about its heading)."""
    keep = list(range(len(local_poses)))
    while len(keep) >= window:
        fit = fit_anchor(local_poses[keep], ref_poses[keep], axes)
        if fit.rms_m <= rms_m:
            return fit if (window == 1 or fit.span_m >= min_span_m) else None
        keep.pop(int(np.argmax(fit.residuals_m)))
    return None


def geometric_anchor(anchors: list[tuple[int, np.ndarray]], k: int, n: int, trans_m: float,
                     rot_deg: float) -> np.ndarray | None:
    """The newest of the (frame, T_map_session) ``anchors`` of verified matches when the last ``n``
    of them (within 2n frames of frame k) all imply the same anchor (within trans_m / rot_deg)."""
    recent = [(j, T) for j, T in anchors if k - j < 2 * n]
    if n <= 0 or len(recent) < n:
        return None
    T_new = recent[-1][1]
    for _, T in recent[-n:-1]:
        D = np.linalg.inv(T_new) @ T
        if np.linalg.norm(D[:3, 3]) > trans_m or np.degrees(rotation_angle(D)) > rot_deg:
            return None
    return T_new


def gps_anchor(chain: np.ndarray, fixes: np.ndarray, up_in_body: np.ndarray, axes: tuple[int, int],
                sigma_m: float) -> np.ndarray | None:
    """T_map_chain (4, 4) from chain poses (n, 4, 4) and their fixes (n, 3): the chain's up (the
    body's, ``up_in_body``) turned onto the map's, then the heading and position of a planar rigid
    fit; None until the fixes span more than ``sigma_m`` (the heading is not observable before)."""
    a, b = axes
    if len(fixes) < 3 or np.ptp(fixes[:, [a, b]], axis=0).max() < 2.0 * sigma_m:
        return None
    from scipy.spatial.transform import Rotation

    u = chain[:, :3, :3] @ up_in_body
    up = np.zeros(3)
    up[3 - a - b] = 1.0
    R0 = Rotation.align_vectors(up[None], u.mean(axis=0)[None])[0].as_matrix()  # level the chain
    x = chain[:, :3, 3] @ R0.T
    xc, yc = x[:, [a, b]] - x[:, [a, b]].mean(0), fixes[:, [a, b]] - fixes[:, [a, b]].mean(0)
    # 2-D Procrustes for the rotation about up, by hand: evo's Umeyama (fit_anchor) refuses the
    # rank-1 covariance of a straight track, where the heading is still well defined
    H = xc.T @ yc
    th = np.arctan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
    R = plane_rotation(np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]), axes) @ R0
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, fixes.mean(axis=0) - R @ chain[:, :3, 3].mean(axis=0)
    return T


class GpsJoin:
    """Joins a lost session to the map by its own GPS fixes (``session.tracking.query_gps``): every
    fix is a factor of the session (Track.add_gps); while lost, once the fixes of the session span
    more than their sigma, the rigid fit of its chain to them anchors it (``gps_anchor``)."""

    def __init__(self, map_poses: np.ndarray, axes: tuple[int, int]) -> None:
        self.axes = axes
        self.up = body_up(map_poses, axes)
        self.pending: list[tuple[int, np.ndarray]] = []  # (frame, fix position) of the current lost session

    def on_fix(self, k: int, fix, track, cfg) -> str | None:
        """Frame k's fix into ``track``; how the session was joined, or None."""
        floor = cfg.slam.backend.gps_sigma_m
        track.add_gps(k, fix, floor)
        if track.state is State.tracking:
            return None
        self.pending = [(j, p) for j, p in self.pending if track.in_session(j)] + [(k, np.asarray(fix.position, np.float64))]
        T = gps_anchor(np.stack([track.local[j] for j, _ in self.pending]), np.stack([p for _, p in self.pending]),
                       self.up, self.axes, floor)
        if T is None:
            return None
        track.anchor(T)
        how, self.pending = f"{len(self.pending)} GPS fixes", []
        return how
