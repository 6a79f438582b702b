"""Monocular visual odometry: essential matrix initialisation, triangulated map points, PnP tracking.

1. Initialise: KLT-track corners from a reference frame until their median parallax exceeds
   ``init_parallax_deg`` (an angle, so the test is the same at any resolution: 1.2 deg is 15 px at
   KITTI's 707-px focal length, 3 px at the town's 147 px); cv2.findEssentialMat (RANSAC) +
   cv2.recoverPose give R and a unit t; the inliers are triangulated. The map's scale is that
   first baseline (= 1), or metric with ``scale_from="depth"`` (median ratio of the depth image
   to the triangulated depth at the reference frame) or ``scale_from="gps"`` (GPS displacement
   over the baseline; give ``track_timestamps`` and ``track_positions`` (N, 3)).
2. Track: KLT from the previous image, PnP RANSAC against the map points (frontend.pnp).
3. Keyframe when inliers drop: corners born at the last keyframe that have no 3-D point yet are
   triangulated between their birth keyframe and now (parallax and reprojection checks), and new
   corners are detected.
Frames before initialisation report ok=False (motion not yet observable), and so does the
initialising step unless it directly follows the reference frame. After a loss the map restarts
with the scale carried over (``carry_scale``): the new baseline is given the length the last
tracked speed would cover over the frames since the loss (a constant-velocity guess of the
scale, as the steps in between are guesses), so the chain keeps one scale, up to drift, instead
of a new arbitrary one per restart (unless ``scale_from`` anchors it). Scale drifts and is
unobservable: evaluate with sim3. The information is PnP's (in map units) times
``information_scale``; without a metric scale source its translation part is in arbitrary units.
"""

from __future__ import annotations

import logging
from typing import Any, Mapping

import numpy as np

from frontend.base import OdometryStep, StereoRig
from frontend.features import detect_corners, is_blank, to_grey, track_klt
from frontend.geometry_utils import inverse_pose, pose_from_rt
from frontend.pnp import solve_pnp
from frontend.stereo import split_params

log = logging.getLogger(__name__)


class MonoOdometry:
    """Params: the tracker's (see frontend.stereo.StereoOdometry) plus init_parallax_deg (1.2;
    init_parallax_px overrides it in pixels), min_triangulation_deg (1.0), carry_scale (True),
    scale_from (None | "depth" | "gps"), track_timestamps, track_positions (for gps), image (which
    image to use: "left" or "rgb"; default: whichever exists)."""

    name = "mono"

    def __init__(self, rig: StereoRig | None = None, init_parallax_deg: float = 1.2,
                 init_parallax_px: float | None = None, min_triangulation_deg: float = 1.0,
                 carry_scale: bool = True, scale_from: str | None = None, track_timestamps: np.ndarray | None = None,
                 track_positions: np.ndarray | None = None, image: str | None = None, **params: Any) -> None:
        if rig is None:
            raise ValueError("mono odometry needs the camera intrinsics (a rig with rig.left.K)")
        if scale_from not in (None, "depth", "gps"):
            raise ValueError(f"mono: scale_from must be None, 'depth' or 'gps', got {scale_from!r}")
        if scale_from == "gps" and (track_timestamps is None or track_positions is None):
            raise ValueError("mono: scale_from='gps' needs track_timestamps and track_positions")
        params.setdefault("information_scale", 0.01)
        self.p, rest = split_params(dict(params))
        if rest:
            raise TypeError(f"mono odometry: unknown parameters {sorted(rest)}")
        self.K = rig.left.K.astype(np.float64)
        f = float(np.sqrt(self.K[0, 0] * self.K[1, 1]))
        self.init_parallax_px = (init_parallax_px if init_parallax_px is not None
                                 else f * np.tan(np.radians(init_parallax_deg)))
        self.carry_scale = carry_scale
        self.min_tri_rad = np.radians(min_triangulation_deg)
        self.scale_from = scale_from
        self.gps_t = None if track_timestamps is None else np.asarray(track_timestamps, np.float64)
        self.gps_p = None if track_positions is None else np.asarray(track_positions, np.float64).reshape(-1, 3)
        self.image = image
        self.reset()

    def reset(self) -> None:
        self._prev: np.ndarray | None = None
        self._initialised = False
        self._started = False
        self._velocity = np.eye(4)
        self._T_w_prev = np.eye(4)
        self._failed_run = 0
        # Tracks: current pixels, birth pixels, birth keyframe pose T_w_kf, 3-D point (NaN if none).
        self._pts = np.zeros((0, 2), np.float32)
        self._birth_px = np.zeros((0, 2), np.float32)
        self._birth_T: list[np.ndarray] = []
        self._xyz = np.zeros((0, 3))
        self._ref_t = 0.0
        self._ref_depth: np.ndarray | None = None
        self._since_ref = 0
        self._speed: float | None = None  # map units per frame at the last tracked step (carry_scale)
        self._since_speed = 0  # frames since that step
        self._guessed = np.eye(4)
        self._scale_source = "baseline = 1"

    # -- helpers ------------------------------------------------------------------------------
    def _grey(self, images: Mapping[str, np.ndarray]) -> np.ndarray:
        key = self.image or ("left" if "left" in images else "rgb")
        if key not in images:
            raise ValueError(f"mono odometry needs a '{key}' image, got {sorted(images)}")
        return to_grey(images[key], key)

    def _guess(self) -> np.ndarray:
        return self._velocity.copy() if self._failed_run <= self.p.max_guess_frames else np.eye(4)

    def _fail(self, msg: str) -> OdometryStep:
        self._failed_run += 1
        return OdometryStep.failed(self._guess(), msg)

    def _start_reference(self, grey: np.ndarray, t: float, images: Mapping[str, np.ndarray]) -> None:
        pts = detect_corners(grey, self.p.features)
        self._set_tracks(pts, pts.copy(), [np.eye(4)] * len(pts), np.full((len(pts), 3), np.nan))
        self._initialised = False
        self._T_w_prev = np.eye(4)
        self._ref_t = t
        self._ref_depth = images.get("depth")
        self._since_ref = 0
        self._guessed = np.eye(4)  # the guesses reported since this reference frame

    def _set_tracks(self, pts, birth, birth_T, xyz) -> None:
        self._pts, self._birth_px, self._birth_T, self._xyz = pts.astype(np.float32), birth.astype(np.float32), list(birth_T), xyz

    def _keep(self, m: np.ndarray) -> None:
        idx = np.flatnonzero(m)
        self._set_tracks(self._pts[idx], self._birth_px[idx], [self._birth_T[i] for i in idx], self._xyz[idx])

    def _gps_at(self, t: float) -> np.ndarray:
        assert self.gps_t is not None and self.gps_p is not None
        return np.array([np.interp(t, self.gps_t, self.gps_p[:, k]) for k in range(3)])

    def _triangulate(self, T_w_a: np.ndarray, T_w_b: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (N, 3) in the world from pixels in frames a and b; ok where in front, parallax, reprojection."""
        import cv2

        Pa = self.K @ inverse_pose(T_w_a)[:3]
        Pb = self.K @ inverse_pose(T_w_b)[:3]
        X = cv2.triangulatePoints(Pa, Pb, pa.T.astype(np.float64), pb.T.astype(np.float64))
        X = (X[:3] / X[3]).T
        ok = np.ones(len(X), bool)
        rays = []
        for T, px in ((T_w_a, pa), (T_w_b, pb)):
            pc = (inverse_pose(T)[:3, :3] @ X.T).T + inverse_pose(T)[:3, 3]
            ok &= pc[:, 2] > 0
            proj = (self.K @ pc.T).T
            ok &= np.linalg.norm(proj[:, :2] / proj[:, 2:3] - px, axis=1) < self.p.reproj_px
            rays.append(X - T[:3, 3])
        cosang = np.sum(rays[0] * rays[1], 1) / (np.linalg.norm(rays[0], axis=1) * np.linalg.norm(rays[1], axis=1) + 1e-12)
        ok &= cosang < np.cos(self.min_tri_rad)
        return X, ok

    # -- the step -----------------------------------------------------------------------------
    def step(self, timestamp: float, images: Mapping[str, np.ndarray], points: np.ndarray | None = None) -> OdometryStep:
        grey = self._grey(images)
        self._since_speed += 1
        if is_blank(grey, self.p.blank_min_mean, self.p.blank_min_std):
            self._prev = None
            return self._fail("dark or blank frame")
        if self._prev is None:
            self._start_reference(grey, timestamp, images)
            self._prev = grey
            if not self._started:
                self._started = True
                return OdometryStep(np.eye(4), np.zeros((6, 6)), True, len(self._pts), True, "reference frame")
            return self._fail("re-initialising: new reference frame")
        tracked, ok = track_klt(self._prev, grey, self._pts, self.p.features)
        self._pts = tracked
        self._keep(ok)
        self._prev = grey
        if len(self._pts) < self.p.min_inliers:
            self._prev = None
            return self._fail(f"tracking lost: {len(self._pts)} tracks")
        if not self._initialised:
            self._since_ref += 1
            return self._try_initialise(timestamp, images)
        return self._track()

    def _try_initialise(self, timestamp: float, images: Mapping[str, np.ndarray]) -> OdometryStep:
        import cv2

        parallax = np.median(np.linalg.norm(self._pts - self._birth_px, axis=1))
        if parallax < self.init_parallax_px:
            return self._wait(f"initialising: parallax {parallax:.1f} px")
        E, mask = cv2.findEssentialMat(self._birth_px, self._pts, self.K, cv2.RANSAC, 0.999, 1.0)
        if E is None or E.shape != (3, 3):
            return self._wait("initialising: no essential matrix")
        n, R, t, mask = cv2.recoverPose(E, self._birth_px, self._pts, self.K, mask=mask)
        if n < self.p.min_init_points:
            return self._wait(f"initialising: only {n} points pass the cheirality check")
        T_ref_curr = inverse_pose(pose_from_rt(R, t.ravel()))  # recoverPose gives T_curr_ref, |t| = 1
        inl = mask.ravel() > 0
        X, okx = self._triangulate(np.eye(4), T_ref_curr, self._birth_px, self._pts)
        okx &= inl
        if okx.sum() < self.p.min_init_points:
            return self._wait(f"initialising: only {int(okx.sum())} points triangulate")
        scale = self._init_scale(timestamp, X[okx], okx)
        if scale is None:
            return self._wait("initialising: no metric scale from " + str(self.scale_from))
        T_ref_curr[:3, 3] *= scale
        self._xyz = np.where(okx[:, None], X * scale, np.nan)
        self._keep(okx)
        self._initialised = True
        self._failed_run = 0
        self._velocity = self._per_frame(T_ref_curr, self._since_ref)
        self._speed, self._since_speed = float(np.linalg.norm(self._velocity[:3, 3])), 0
        self._T_w_prev = T_ref_curr
        from frontend.pnp import pose_information

        pc = (inverse_pose(T_ref_curr)[:3, :3] @ self._xyz.T).T + inverse_pose(T_ref_curr)[:3, 3]
        info = pose_information(pc, self.K, 1.0) * self.p.information_scale
        self._new_keyframe()
        msg = f"initialised, scale {scale:.3f} ({self.scale_from or self._scale_source})"
        if self._since_ref > 1:
            # The frames in between were reported as guesses; this step carries the motion since the
            # reference less those guesses: a chain-consistent guess, not an edge.
            return OdometryStep.failed(inverse_pose(self._guessed) @ T_ref_curr, msg + f" over {self._since_ref} frames")
        return OdometryStep(T_ref_curr, info, True, int(okx.sum()), True, msg)

    @staticmethod
    def _per_frame(T: np.ndarray, frames: int) -> np.ndarray:
        """The constant per-frame motion that composes to T over ``frames`` frames (screw-linear)."""
        from scipy.spatial.transform import Rotation

        if frames <= 1:
            return T.copy()
        return pose_from_rt(Rotation.from_rotvec(Rotation.from_matrix(T[:3, :3]).as_rotvec() / frames).as_matrix(),
                            T[:3, 3] / frames)

    def _wait(self, msg: str) -> OdometryStep:
        """A frame of the initialisation: the constant-velocity guess once a speed is known (a
        restart), identity before the first initialisation."""
        g = self._guess() if self._carrying() else np.eye(4)
        self._failed_run += 1
        self._guessed = self._guessed @ g
        return OdometryStep.failed(g, msg)

    def _carrying(self) -> bool:
        """Does a restart take the last tracked speed as its scale? Only shortly after tracking
        (a constant-velocity guess over a long gap says nothing of the scale)."""
        return self.carry_scale and self._speed is not None and self._since_speed <= 2 * self.p.max_guess_frames

    def _init_scale(self, timestamp: float, X: np.ndarray, okx: np.ndarray) -> float | None:
        if self.scale_from is None:
            if self._carrying() and self._speed > 0:
                self._scale_source = "carried from the last tracked speed"
                return self._speed * self._since_ref
            self._scale_source = "baseline = 1"
            return 1.0
        if self.scale_from == "gps":
            d = np.linalg.norm(self._gps_at(timestamp) - self._gps_at(self._ref_t))
            return float(d) if d > 1e-3 else None
        if self._ref_depth is None:
            return None
        px = self._birth_px[okx]
        h, w = self._ref_depth.shape[:2]
        u = np.clip(np.round(px[:, 0]).astype(int), 0, w - 1)
        v = np.clip(np.round(px[:, 1]).astype(int), 0, h - 1)
        z = self._ref_depth[v, u]
        good = (z > 0) & np.isfinite(z) & (X[:, 2] > 0)
        return float(np.median(z[good] / X[good, 2])) if good.sum() >= 10 else None

    def _track(self) -> OdometryStep:
        has3d = ~np.isnan(self._xyz[:, 0])
        guess = self._T_w_prev @ self._velocity
        r = solve_pnp(self._xyz[has3d], self._pts[has3d], self.K, guess, self.p.reproj_px, self.p.ransac_iterations,
                      min_inliers=self.p.min_inliers, min_sigma_px=self.p.min_sigma_px)
        if not r.ok:
            self._prev = None
            return self._fail(f"tracking lost: {r.message}")
        # Drop 3-D tracks that are PnP outliers; keep the tracks still waiting for triangulation.
        idx3 = np.flatnonzero(has3d)
        bad = np.ones(len(idx3), bool)
        bad[r.inliers] = False
        keep = np.ones(len(self._pts), bool)
        keep[idx3[bad]] = False
        self._keep(keep)
        T_prev_curr = inverse_pose(self._T_w_prev) @ r.T_ref_curr
        self._T_w_prev = r.T_ref_curr
        self._velocity = T_prev_curr
        self._speed, self._since_speed = float(np.linalg.norm(T_prev_curr[:3, 3])), 0
        self._failed_run = 0
        n = len(r.inliers)
        kf = n < self.p.kf_min_inliers
        if kf:
            self._new_keyframe()
        return OdometryStep(T_prev_curr, r.information * self.p.information_scale, True, n, kf, f"rms {r.rms_px:.2f} px")

    def _new_keyframe(self) -> None:
        """Triangulate waiting tracks against their birth keyframe; detect new corners born here."""
        T_now = self._T_w_prev
        wait = np.flatnonzero(np.isnan(self._xyz[:, 0]))
        # Waiting tracks that fail (too little parallax yet) are retried at the next keyframe.
        for key in {id(self._birth_T[i]) for i in wait}:
            grp = np.array([i for i in wait if id(self._birth_T[i]) == key])
            X, ok = self._triangulate(self._birth_T[grp[0]], T_now, self._birth_px[grp], self._pts[grp])
            self._xyz[grp[ok]] = X[ok]
        new = detect_corners(self._prev, self.p.features, existing=self._pts, max_new=self.p.features.max_corners - len(self._pts))
        T = T_now.copy()
        self._set_tracks(np.concatenate([self._pts, new]), np.concatenate([self._birth_px, new]),
                         self._birth_T + [T] * len(new), np.concatenate([self._xyz, np.full((len(new), 3), np.nan)]))
