"""PnP RANSAC + Levenberg-Marquardt refinement, and the information matrix of the resulting pose.

Information model (documented, honest): each inlier's reprojection residual is Gaussian with
covariance  sigma_px^2 I + J_X Sigma_X J_X^T , where sigma_px is the inliers' measured RMS
(floored at ``min_sigma_px``) and Sigma_X the 3-D point's depth uncertainty along its viewing
ray (from stereo disparity noise or the depth sensor model). The pose information is the
Gauss-Newton  sum_i J_i^T W_i J_i  at the solution, with J_i the derivative of pixel i w.r.t. a
right perturbation  T_ref_curr * Exp([w, v])  in GTSAM's (rx, ry, rz, tx, ty, tz) order. It
treats points as independent, so it is optimistic by a factor the source can scale
(``information_scale``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PnpResult:
    """T_ref_curr: (4, 4) current camera in the reference (3-D point) frame; inliers: (M,) indices."""

    T_ref_curr: np.ndarray
    inliers: np.ndarray
    rms_px: float
    information: np.ndarray
    ok: bool
    message: str = ""


def _skew(p: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    z = np.zeros(len(p))
    return np.stack([np.stack([z, -p[:, 2], p[:, 1]], -1), np.stack([p[:, 2], z, -p[:, 0]], -1),
                     np.stack([-p[:, 1], p[:, 0], z], -1)], 1)


def pose_information(points_curr: np.ndarray, K: np.ndarray, sigma_px: float, depth_sigma: np.ndarray | None = None,
                     depth_dirs: np.ndarray | None = None) -> np.ndarray:
    """(6, 6) information of T_ref_curr from (N, 3) points in the current camera frame.

    depth_sigma: (N,) standard deviation of each point's depth [m] (None: exact points).
    depth_dirs: (N, 3) direction (in the current frame) along which a unit depth error moves the
      point: the viewing ray of the camera that measured the depth, scaled to unit z there. The
      current camera's own ray would be invisible in its image, so it must come from the reference.
    """
    p = np.asarray(points_curr, np.float64)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    fx, fy = K[0, 0], K[1, 1]
    Jp = np.zeros((len(p), 2, 3))  # d pixel / d point
    Jp[:, 0, 0] = fx / z
    Jp[:, 0, 2] = -fx * x / z**2
    Jp[:, 1, 1] = fy / z
    Jp[:, 1, 2] = -fy * y / z**2
    # Right perturbation: p' = Exp(-xi) p ~ p + p x w - v  =>  dp/dw = [p]x, dp/dv = -I.
    Jxi = np.concatenate([_skew(p), -np.broadcast_to(np.eye(3), (len(p), 3, 3))], axis=2)
    J = Jp @ Jxi  # (N, 2, 6)
    cov = np.broadcast_to(np.eye(2) * sigma_px**2, (len(p), 2, 2)).copy()
    if depth_sigma is not None:
        if depth_dirs is None:
            raise ValueError("pose_information: depth_sigma needs depth_dirs")
        Jd = Jp @ np.asarray(depth_dirs, np.float64)[:, :, None]  # (N, 2, 1)
        cov += (Jd @ Jd.transpose(0, 2, 1)) * (np.asarray(depth_sigma) ** 2)[:, None, None]
    W = np.linalg.inv(cov)
    return np.einsum("nai,nab,nbj->ij", J, W, J)


def solve_pnp(points_ref: np.ndarray, pixels: np.ndarray, K: np.ndarray, guess_T_ref_curr: np.ndarray | None = None,
              reproj_px: float = 2.0, iterations: int = 100, confidence: float = 0.999, min_inliers: int = 12,
              depth_sigma: np.ndarray | None = None, min_sigma_px: float = 0.5) -> PnpResult:
    """Pose of the current camera from (N, 3) reference-frame points and their (N, 2) pixels."""
    import cv2

    from frontend.geometry_utils import inverse_pose, pose_from_rt

    n = len(points_ref)
    if n < max(min_inliers, 6):
        return PnpResult(np.eye(4), np.zeros(0, int), np.inf, np.zeros((6, 6)), False, f"only {n} correspondences")
    obj = np.ascontiguousarray(points_ref, np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(pixels, np.float64).reshape(-1, 1, 2)
    use_guess = guess_T_ref_curr is not None
    rvec = np.zeros((3, 1))
    tvec = np.zeros((3, 1))
    if use_guess:
        T_cr = inverse_pose(guess_T_ref_curr)
        rvec = cv2.Rodrigues(T_cr[:3, :3])[0]
        tvec = T_cr[:3, 3:].copy()
    ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, K, None, rvec, tvec, useExtrinsicGuess=use_guess,
                                             iterationsCount=iterations, reprojectionError=reproj_px,
                                             confidence=confidence, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or inl is None or len(inl) < min_inliers:
        k = 0 if inl is None else len(inl)
        return PnpResult(np.eye(4), np.zeros(0, int), np.inf, np.zeros((6, 6)), False, f"PnP RANSAC: {k} inliers of {n}")
    inl = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, None, rvec, tvec)
    # Re-select inliers with the refined pose, then refine once more on that set.
    proj = cv2.projectPoints(obj, rvec, tvec, K, None)[0].reshape(-1, 2)
    err = np.linalg.norm(proj - img.reshape(-1, 2), axis=1)
    inl = np.flatnonzero(err < reproj_px)
    if len(inl) < min_inliers:
        return PnpResult(np.eye(4), inl, np.inf, np.zeros((6, 6)), False, f"refined PnP: {len(inl)} inliers of {n}")
    rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, None, rvec, tvec)
    T_curr_ref = pose_from_rt(cv2.Rodrigues(rvec)[0], tvec.ravel())
    proj = cv2.projectPoints(obj[inl], rvec, tvec, K, None)[0].reshape(-1, 2)
    res = proj - img[inl].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1)) / 2.0))  # per-axis RMS
    pc = (T_curr_ref[:3, :3] @ points_ref[inl].T).T + T_curr_ref[:3, 3]
    if np.any(pc[:, 2] <= 0):
        return PnpResult(np.eye(4), inl, rms, np.zeros((6, 6)), False, "inlier points behind the camera")
    ds = dirs = None
    if depth_sigma is not None:
        ds = np.asarray(depth_sigma)[inl]
        Xr = points_ref[inl]
        dirs = (T_curr_ref[:3, :3] @ (Xr / Xr[:, 2:3]).T).T  # the reference camera's rays, seen from here
    info = pose_information(pc, K, max(rms, min_sigma_px), ds, dirs)
    return PnpResult(inverse_pose(T_curr_ref), inl, rms, info, True)
