"""Geometric verification of a place match: features + essential matrix, or PnP with depth.

A recognizer names a reference place; before it becomes a pose-graph constraint the two images
must agree geometrically. ORB (or SIFT) features are matched with Lowe's ratio test, then
- with a depth image for one of the two frames: PnP + RANSAC on its back-projected points gives
  the metric relative pose;
- without depth: the essential matrix (RANSAC) and its cheirality check give the rotation and
  the translation direction (unit length, scale unknown).
Everything is OpenCV; poses are 4x4 float64 T_ref_query (maps query-camera points to the
reference camera).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

FEATURES = ("orb", "sift")


@dataclass(frozen=True)
class VerificationResult:
    """T_ref_query: (4, 4) float64 or None when the match is rejected; inliers: RANSAC inliers;
    metric: True when the translation has metric scale (PnP with depth), False for a unit
    direction (essential matrix); message: why it was rejected, or how it was accepted."""

    T_ref_query: np.ndarray | None
    inliers: int
    metric: bool = False
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.T_ref_query is not None


def _grey(image: np.ndarray) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return img


def match_features(query_image: np.ndarray, ref_image: np.ndarray, features: str = "orb",
                   max_features: int = 3000, ratio: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Ratio-test matches -> pixel coordinates pts_query (M, 2), pts_ref (M, 2) float64."""
    import cv2

    det, norm = _detector(features, max_features)
    kq, dq = det.detectAndCompute(_grey(query_image), None)
    kr, dr = det.detectAndCompute(_grey(ref_image), None)
    if dq is None or dr is None or len(kq) < 2 or len(kr) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    pairs = cv2.BFMatcher(norm).knnMatch(dq, dr, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    pq = np.array([kq[m.queryIdx].pt for m in good], np.float64).reshape(-1, 2)
    pr = np.array([kr[m.trainIdx].pt for m in good], np.float64).reshape(-1, 2)
    return pq, pr


def _backproject(pts: np.ndarray, depth: np.ndarray, K: np.ndarray, max_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (M, 2) + depth image (H, W) metres -> 3-D points (M, 3) and a validity mask."""
    u = np.round(pts[:, 0]).astype(int)
    v = np.round(pts[:, 1]).astype(int)
    h, w = depth.shape[:2]
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    z = np.zeros(len(pts))
    z[inside] = depth[v[inside], u[inside]]
    ok = inside & np.isfinite(z) & (z > 0) & (z < max_depth)
    x = (pts[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (pts[:, 1] - K[1, 2]) / K[1, 1] * z
    return np.c_[x, y, z], ok


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def verify(
    query_image: np.ndarray,
    ref_image: np.ndarray,
    K: np.ndarray,
    ref_depth: np.ndarray | None = None,
    query_depth: np.ndarray | None = None,
    features: str = "orb",
    min_inliers: int = 30,
    ratio: float = 0.8,
    ransac_px: float = 1.5,
    max_depth: float = 80.0,
) -> VerificationResult:
    """Relative pose T_ref_query of two views of one place, or a rejection.

    query_image, ref_image: (H, W) or (H, W, 3) uint8 from cameras with the same intrinsics K
    (3, 3); ref_depth / query_depth: optional (H, W) float metres aligned with that image (0 or
    NaN = unknown); min_inliers: fewer RANSAC inliers reject the match.
    """
    import cv2

    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got {K.shape}")
    pq, pr = match_features(query_image, ref_image, features, ratio=ratio)
    if len(pq) < max(min_inliers, 8):
        return VerificationResult(None, 0, False, f"{len(pq)} feature matches < {max(min_inliers, 8)}")
    for depth, pts3_from, pts2_to, invert in ((ref_depth, pr, pq, True), (query_depth, pq, pr, False)):
        if depth is None:
            continue
        X, ok = _backproject(pts3_from, np.asarray(depth, np.float64), K, max_depth)
        if ok.sum() < max(min_inliers, 6):
            continue
        found, rvec, tvec, inl = cv2.solvePnPRansac(
            X[ok], pts2_to[ok], K, None, reprojectionError=2.0 * ransac_px, iterationsCount=500,
            flags=cv2.SOLVEPNP_EPNP,
        )
        n = 0 if inl is None else len(inl)
        if not found or n < min_inliers:
            continue
        idx = inl.ravel()
        _, rvec, tvec = cv2.solvePnP(X[ok][idx], pts2_to[ok][idx], K, None, rvec, tvec, True, cv2.SOLVEPNP_ITERATIVE)
        T = _pose(cv2.Rodrigues(rvec)[0], tvec)  # maps points of the depth frame into the other
        return VerificationResult(np.linalg.inv(T) if invert else T, n, True, f"PnP, {n} inliers")
    E, mask = cv2.findEssentialMat(pq, pr, K, method=cv2.RANSAC, prob=0.999, threshold=ransac_px)
    if E is None or E.shape != (3, 3):
        return VerificationResult(None, 0, False, "no essential matrix")
    n, R, t, mask = cv2.recoverPose(E, pq, pr, K, mask=mask)
    if n < min_inliers:
        return VerificationResult(None, int(n), False, f"{n} inliers < {min_inliers}")
    # recoverPose: X_ref = R X_query + t (points1 = query, points2 = reference).
    return VerificationResult(_pose(R, t / max(np.linalg.norm(t), 1e-12)), int(n), False, f"essential matrix, {n} inliers")


def _detector(features: str, max_features: int):
    import cv2

    if features == "orb":
        return cv2.ORB_create(nfeatures=max_features), cv2.NORM_HAMMING
    if features == "sift":
        return cv2.SIFT_create(nfeatures=max_features), cv2.NORM_L2
    raise ValueError(f"unknown features {features!r}; choose from {', '.join(FEATURES)}")


def triangulated_depth(image: np.ndarray, other_image: np.ndarray, K: np.ndarray, T_other_image: np.ndarray,
                       features: str = "orb", max_features: int = 3000, reproj_px: float = 2.0,
                       min_parallax_deg: float = 1.0, max_depth: float = 80.0, fb_px: float = 1.0,
                       ) -> tuple[np.ndarray, int]:
    """A sparse depth image (H, W) float64 metres for ``image`` (0 = unknown) from the known
    relative pose ``T_other_image`` (4, 4: maps points of ``image``'s camera into the other's) of a
    second view: the structure of a monocular map, triangulated from two of its keyframes.

    The keypoints are those ``verify`` will detect on ``image`` (same detector and count), each
    followed into ``other_image`` by pyramidal KLT (forward-backward within ``fb_px``): so the
    depth sits at the very pixels a later ``verify(..., ref_depth=depth)`` matches. Points must lie
    in front of both cameras, reproject within ``reproj_px`` in both and see ``min_parallax_deg``
    of parallax. Returns (depth, number of points)."""
    import cv2

    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_other_image, dtype=np.float64)
    ga, gb = _grey(image), _grey(other_image)
    h, w = ga.shape[:2]
    depth = np.zeros((h, w))
    det, _ = _detector(features, max_features)
    kp = det.detect(ga, None)
    if len(kp) < 8:
        return depth, 0
    pa = np.array([k.pt for k in kp], np.float32).reshape(-1, 1, 2)
    lk = dict(winSize=(21, 21), maxLevel=4, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    pb, st, _ = cv2.calcOpticalFlowPyrLK(ga, gb, pa, None, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(gb, ga, pb, None, **lk)
    good = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm((back - pa).reshape(-1, 2), axis=1) < fb_px)
    pa, pb = pa.reshape(-1, 2)[good].astype(np.float64), pb.reshape(-1, 2)[good].astype(np.float64)
    if len(pa) < 8:
        return depth, 0
    P1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = K @ T[:3]
    X = cv2.triangulatePoints(P1, P2, pa.T, pb.T)
    X = (X[:3] / np.where(np.abs(X[3]) < 1e-12, 1e-12, X[3])).T  # in image's camera
    Xb = X @ T[:3, :3].T + T[:3, 3]
    ok = (X[:, 2] > 0) & (Xb[:, 2] > 0) & (X[:, 2] < max_depth)
    for pts, Y in ((pa, X), (pb, Xb)):
        proj = Y @ K.T
        z = np.where(np.abs(proj[:, 2:3]) < 1e-12, 1e-12, proj[:, 2:3])
        ok &= np.linalg.norm(proj[:, :2] / z - pts, axis=1) < reproj_px
    c_b = -T[:3, :3].T @ T[:3, 3]  # the other camera's centre in image's frame
    cos = np.sum(X * (X - c_b), 1) / (np.linalg.norm(X, axis=1) * np.linalg.norm(X - c_b, axis=1) + 1e-12)
    ok &= cos < np.cos(np.radians(min_parallax_deg))
    u = np.clip(np.round(pa[ok, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(pa[ok, 1]).astype(int), 0, h - 1)
    depth[v, u] = X[ok, 2]
    return depth, int(ok.sum())
