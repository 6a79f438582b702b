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
MAX_FEATURES = 3000  # keypoints detected per image
# Fewer keypoints than one per KEYPOINT_CELL_PX^2 pixels: the detector is asked again at half its
# contrast (SIFT) / FAST threshold (ORB), up to DETECT_RETRIES times, as ORB-SLAM falls back from
# its FAST threshold 20 to 7 in cells that find too few corners. Measured on the town at 256 x 192
# (mono rain session, 67 correct matches): day views give 220-400 SIFT keypoints at OpenCV's 0.04,
# rain views 32-73, so a match had 14 feature matches (median) and 1 in 67 verified metrically;
# at 0.02 / 0.01 the rain views match 29 / 37 and 7 / 9 of 67 verify metrically (46-47 by rotation).
KEYPOINT_CELL_PX = 16
DETECT_RETRIES = 2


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


@dataclass(frozen=True)
class ImageFeatures:
    """The keypoints of one image as ``verify`` matches them, computed once and kept (a map keeps
    its keyframes' features, as ORB-SLAM's keyframes keep their descriptors).

    pts: (M, 2) float32 pixel coordinates (OpenCV's own keypoint precision); desc: (M, D)
    descriptors (ORB: uint8 bits; SIFT: OpenCV's integer-valued floats, held as uint8, exactly);
    depth: (M,) metres at each keypoint's pixel (0 = unknown), or None; features: the detector."""

    pts: np.ndarray
    desc: np.ndarray
    depth: np.ndarray | None = None
    features: str = "orb"

    def __len__(self) -> int:
        return len(self.pts)


def extract_features(image: np.ndarray, features: str = "orb", max_features: int = MAX_FEATURES,
                     depth: np.ndarray | None = None) -> ImageFeatures:
    """Keypoints and descriptors of ``image`` (and the depth image's value at each, when given)."""
    kp, desc = _detect(_grey(image), features, max_features, describe=True)
    pts = np.array([k.pt for k in kp], np.float32).reshape(-1, 2)
    if desc is None:
        desc = np.zeros((0, 32 if features == "orb" else 128), np.uint8)
    elif desc.dtype != np.uint8 and len(desc) and np.all(desc == np.round(desc)) and desc.min() >= 0 and desc.max() <= 255:
        desc = desc.astype(np.uint8)  # SIFT's floats are whole numbers in 0..255: a quarter of the bytes
    z = None
    if depth is not None:
        d = np.asarray(depth, np.float64)
        z = np.zeros(len(pts), np.float32)
        u, v = np.round(pts[:, 0]).astype(int), np.round(pts[:, 1]).astype(int)
        inside = (u >= 0) & (u < d.shape[1]) & (v >= 0) & (v < d.shape[0])
        zi = d[v[inside], u[inside]]
        z[inside] = np.where(np.isfinite(zi), zi, 0.0)
    return ImageFeatures(pts, desc, z, features)


def _as_features(x, features: str, max_features: int, depth: np.ndarray | None = None) -> ImageFeatures:
    if isinstance(x, ImageFeatures):
        if x.features != features:
            raise ValueError(f"features computed with {x.features!r}, verification asks for {features!r}")
        return x
    return extract_features(x, features, max_features, depth)


def _match(fq: ImageFeatures, fr: ImageFeatures, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Ratio-test matches as keypoint indices (iq, ir)."""
    import cv2

    if len(fq) < 2 or len(fr) < 2:
        return np.zeros(0, int), np.zeros(0, int)
    norm = cv2.NORM_HAMMING if fq.features == "orb" else cv2.NORM_L2
    dq, dr = (f.desc if fq.features == "orb" else f.desc.astype(np.float32) for f in (fq, fr))
    pairs = cv2.BFMatcher(norm).knnMatch(dq, dr, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    return np.array([m.queryIdx for m in good], int), np.array([m.trainIdx for m in good], int)


def match_features(query_image, ref_image, features: str = "orb",
                   max_features: int = MAX_FEATURES, ratio: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Ratio-test matches -> pixel coordinates pts_query (M, 2), pts_ref (M, 2) float64; either
    side an image or its ``ImageFeatures``."""
    fq, fr = _as_features(query_image, features, max_features), _as_features(ref_image, features, max_features)
    iq, ir = _match(fq, fr, ratio)
    return fq.pts[iq].astype(np.float64).reshape(-1, 2), fr.pts[ir].astype(np.float64).reshape(-1, 2)


def _lift(pts: np.ndarray, z: np.ndarray, K: np.ndarray, max_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (M, 2) at depths z (M,) -> 3-D points (M, 3) and a validity mask."""
    z = np.asarray(z, np.float64)
    ok = np.isfinite(z) & (z > 0) & (z < max_depth)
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
    (3, 3), or their ``ImageFeatures`` (``extract_features``, same detector; with its ``depth``
    the side needs no depth image); ref_depth / query_depth: optional (H, W) float metres aligned
    with that image (0 or NaN = unknown); min_inliers: fewer RANSAC inliers reject the match.
    """
    import cv2

    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got {K.shape}")
    fq = _as_features(query_image, features, MAX_FEATURES, query_depth)
    fr = _as_features(ref_image, features, MAX_FEATURES, ref_depth)
    iq, ir = _match(fq, fr, ratio)
    pq, pr = fq.pts[iq].astype(np.float64).reshape(-1, 2), fr.pts[ir].astype(np.float64).reshape(-1, 2)
    if len(pq) < max(min_inliers, 8):
        return VerificationResult(None, 0, False, f"{len(pq)} feature matches < {max(min_inliers, 8)}")
    for f, i, pts3_from, pts2_to, invert in ((fr, ir, pr, pq, True), (fq, iq, pq, pr, False)):
        if f.depth is None:
            continue
        X, ok = _lift(pts3_from, f.depth[i], K, max_depth)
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


def _detector(features: str, max_features: int, strictness: float = 1.0):
    """The detector at ``strictness`` x OpenCV's default threshold (SIFT contrast 0.04, ORB FAST 20);
    ``_match`` picks the matching norm from the features' kind."""
    import cv2

    if features == "orb":
        return cv2.ORB_create(nfeatures=max_features, fastThreshold=max(1, int(round(20 * strictness))))
    if features == "sift":
        return cv2.SIFT_create(nfeatures=max_features, contrastThreshold=0.04 * strictness)
    raise ValueError(f"unknown features {features!r}; choose from {', '.join(FEATURES)}")


def _detect(grey: np.ndarray, features: str, max_features: int, describe: bool = False):
    """Keypoints (and descriptors with ``describe``) of a grey image, the threshold lowered while
    too few are found (``KEYPOINT_CELL_PX``): a dim (night) or veiled (rain, snow) view keeps
    enough keypoints to match, a textured one is detected as OpenCV would by default."""
    want = grey.shape[0] * grey.shape[1] / KEYPOINT_CELL_PX ** 2
    strictness = 1.0
    for _ in range(DETECT_RETRIES + 1):
        det = _detector(features, max_features, strictness)
        kp, desc = det.detectAndCompute(grey, None) if describe else (det.detect(grey, None), None)
        if len(kp) >= want:
            break
        strictness /= 2
    return kp, desc


def triangulated_depth(image: np.ndarray, other_image: np.ndarray, K: np.ndarray, T_other_image: np.ndarray,
                       features: str = "orb", max_features: int = MAX_FEATURES, reproj_px: float = 2.0,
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
    kp, _ = _detect(ga, features, max_features)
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
