"""Image features for the visual sources: grey conversion, GFTT corners, KLT tracking, stereo matching.

OpenCV does the work (goodFeaturesToTrack, calcOpticalFlowPyrLK); this module only fixes the
conventions: points are (N, 2) float32 pixel arrays, validity is an (N,) bool mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def to_grey(image: np.ndarray, name: str = "image") -> np.ndarray:
    """(H, W) uint8 grey from a grey, RGB or RGBA image (uint8, uint16 or float in [0, 1]); RGB as
    the descriptors and verification take them (the application's frames are RGB)."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        code = cv2.COLOR_RGBA2GRAY if img.shape[2] == 4 else cv2.COLOR_RGB2GRAY
        img = cv2.cvtColor(img, code)
    if img.ndim != 2:
        raise ValueError(f"{name}: expected an (H, W) or (H, W, 3) image, got shape {img.shape}")
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img)
    if img.dtype == np.uint16:
        return (img >> 8).astype(np.uint8)
    if np.issubdtype(img.dtype, np.floating):
        return np.clip(np.nan_to_num(img) * 255.0, 0, 255).astype(np.uint8)
    raise ValueError(f"{name}: unsupported image dtype {img.dtype} (use uint8, uint16 or float in [0, 1])")


def is_blank(grey: np.ndarray, min_mean: float = 8.0, min_std: float = 4.0) -> bool:
    """True for dark (mean below ``min_mean``) or textureless (std below ``min_std``) frames."""
    small = grey[::4, ::4]
    return bool(small.mean() < min_mean or small.std() < min_std)


@dataclass(frozen=True)
class FeatureParams:
    """GFTT + KLT settings shared by the visual sources."""

    max_corners: int = 1000
    quality: float = 0.005
    # Corner spacing [px]; None: from the image (``corner_spacing``), so a 256-px image is not
    # held to the spacing that suits a 512-px one.
    min_distance: int | None = None
    klt_window: int = 15
    klt_levels: int = 3
    fb_threshold_px: float = 1.0  # forward-backward KLT consistency
    # The backward pass: off is ~1.5x faster, but on the synthetic town (repetitive facades) it
    # turns 200/200 tracked frames into 194/200 and triples the ATE.
    fb_check: bool = True


# Auto spacing: ``max_corners`` corners at this spacing would cover half the image; capped at 10 px,
# the former fixed value, kept where it already worked (512 x 384 town frames, KITTI's 1226 x 370:
# the rule gives 10 px there anyway, resp. 15 px). At 256 x 192 it gives 5 px: with
# 10 px the snow and rain views kept ~60 corners with depth and stereo VO failed on half the steps
# (at 5 px: 59-60 of 60 steps, see docs/odometry.md).
MAX_AUTO_SPACING_PX = 10


def corner_spacing(p: FeatureParams, shape: tuple[int, ...]) -> int:
    """Minimum distance [px] between corners of an (H, W) image: ``p.min_distance`` or the auto rule."""
    if p.min_distance is not None:
        return int(p.min_distance)
    h, w = shape[:2]
    return int(np.clip(round(np.sqrt(h * w / (2.0 * p.max_corners))), 2, MAX_AUTO_SPACING_PX))


def detect_corners(grey: np.ndarray, p: FeatureParams, existing: np.ndarray | None = None, max_new: int | None = None) -> np.ndarray:
    """GFTT corners (M, 2) float32, at least the corner spacing away from ``existing`` (K, 2) points."""
    import cv2

    n = p.max_corners if max_new is None else max_new
    if n <= 0:
        return np.zeros((0, 2), np.float32)
    spacing = corner_spacing(p, grey.shape)
    mask = None
    if existing is not None and len(existing):
        mask = np.full(grey.shape, 255, np.uint8)
        for x, y in np.round(existing).astype(int):
            cv2.circle(mask, (int(x), int(y)), spacing, 0, -1)
    c = cv2.goodFeaturesToTrack(grey, maxCorners=n, qualityLevel=p.quality, minDistance=spacing, mask=mask, blockSize=5)
    if c is None:
        return np.zeros((0, 2), np.float32)
    return c.reshape(-1, 2).astype(np.float32)


def track_klt(prev: np.ndarray, curr: np.ndarray, pts: np.ndarray, p: FeatureParams, guess: np.ndarray | None = None,
              backward: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Track (N, 2) points from ``prev`` into ``curr``; returns (N, 2) positions and an (N,) ok mask.

    A forward-backward check (``backward``) rejects tracks that do not come back within
    ``fb_threshold_px``.
    """
    import cv2

    if len(pts) == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    p0 = np.ascontiguousarray(pts, np.float32).reshape(-1, 1, 2)
    lk = dict(winSize=(p.klt_window, p.klt_window), maxLevel=p.klt_levels,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    if guess is not None:
        p1 = np.ascontiguousarray(guess, np.float32).reshape(-1, 1, 2).copy()
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, curr, p0, p1, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    else:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, curr, p0, None, **lk)
    ok = st.ravel() == 1
    if backward and p.fb_check:
        # Seeded at the start points, so a shallow pyramid suffices: good tracks come straight back.
        lkb = {**lk, "maxLevel": min(1, p.klt_levels)}
        pb, st2, _ = cv2.calcOpticalFlowPyrLK(curr, prev, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lkb)
        ok &= (st2.ravel() == 1) & (np.linalg.norm((pb - p0).reshape(-1, 2), axis=1) < p.fb_threshold_px)
    p1 = p1.reshape(-1, 2)
    h, w = curr.shape[:2]
    ok &= (p1[:, 0] >= 0) & (p1[:, 1] >= 0) & (p1[:, 0] < w - 1) & (p1[:, 1] < h - 1)
    return p1, ok


def stereo_disparity(left: np.ndarray, right: np.ndarray, pts: np.ndarray, p: FeatureParams,
                     max_dy_px: float = 1.5, min_disparity: float = 0.5, max_disparity: float | None = None, stereo_backward: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Disparity (N,) of left-image points in a rectified pair, by KLT along the row, and an ok mask.

    KLT (rather than dense SGBM) because only the tracked corners need depth: ~10x cheaper.
    Matches must stay on the same row within ``max_dy_px`` and have positive disparity.
    """
    if len(pts) == 0:
        return np.zeros(0), np.zeros(0, bool)
    # Deeper pyramid: disparities reach ~100 px on KITTI, beyond a 3-level KLT's reach.
    sp = FeatureParams(klt_window=p.klt_window, klt_levels=max(p.klt_levels, 4), fb_threshold_px=p.fb_threshold_px)
    # No backward pass: the same-row constraint below already rejects most false matches.
    pr, ok = track_klt(left, right, pts, sp, backward=stereo_backward)
    d = pts[:, 0] - pr[:, 0]
    ok &= np.abs(pr[:, 1] - pts[:, 1]) <= max_dy_px
    ok &= d >= min_disparity
    if max_disparity is not None:
        ok &= d <= max_disparity
    return d.astype(np.float64), ok
