"""Geometric verification recovers a known relative pose (KITTI frames, a synthetic RGB-D pair)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from conftest import shared_path  # noqa: E402

from loop_closure.verification import verify  # noqa: E402


def _kitti():
    root = shared_path("kitti-snippet-1")
    lines = (root / "calib.txt").read_text().split("\n")
    P0 = np.array([float(v) for v in lines[0].split()[-12:]]).reshape(3, 4)
    poses = np.loadtxt(root / "poses.txt").reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(poses), 1, 1))
    T[:, :3] = poses
    return root, P0[:, :3], T


def _angle_deg(R):
    return np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def test_essential_matrix_on_kitti_frames():
    import cv2

    root, K, T_w = _kitti()
    q = cv2.imread(str(root / "image_l" / "000004.png"), cv2.IMREAD_GRAYSCALE)
    r = cv2.imread(str(root / "image_l" / "000000.png"), cv2.IMREAD_GRAYSCALE)
    res = verify(q, r, K)
    assert res.ok and not res.metric and res.inliers >= 100
    T_true = np.linalg.inv(T_w[0]) @ T_w[4]
    R_err = _angle_deg(res.T_ref_query[:3, :3].T @ T_true[:3, :3])
    t_true = T_true[:3, 3] / np.linalg.norm(T_true[:3, 3])
    dir_err = np.degrees(np.arccos(np.clip(res.T_ref_query[:3, 3] @ t_true, -1, 1)))
    assert R_err < 0.5
    assert dir_err < 5.0  # the baseline direction (mostly forward along z)


def test_unrelated_images_are_rejected(rng):
    a = rng.integers(0, 256, (240, 320), dtype=np.uint8)
    b = rng.integers(0, 256, (240, 320), dtype=np.uint8)
    K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    res = verify(a, b, K)
    assert not res.ok and res.T_ref_query is None and res.message


def test_pnp_with_depth_on_a_synthetic_textured_plane(rng):
    import cv2

    K = np.array([[400.0, 0, 240], [0, 400, 180], [0, 0, 1]])
    tex = cv2.GaussianBlur(rng.integers(0, 256, (900, 1200), dtype=np.uint8), (3, 3), 0)
    # A fronto-parallel textured wall 5 m ahead of the reference camera: a homography per view.
    def render(T_cam_wall):
        # wall texture pixel (x, y) -> wall point ((x - 600) / 100, (y - 450) / 100, 0) metres
        A = np.array([[0.01, 0, -6.0], [0, 0.01, -4.5], [0, 0, 1]])
        H = K @ np.c_[T_cam_wall[:3, :2], T_cam_wall[:3, 3]] @ A
        return cv2.warpPerspective(tex, H, (480, 360))

    T_ref_wall = np.eye(4)
    T_ref_wall[2, 3] = 5.0
    T_ref_query = np.eye(4)
    T_ref_query[:3, :3] = cv2.Rodrigues(np.array([0.02, -0.05, 0.01]))[0]
    T_ref_query[:3, 3] = [0.3, -0.1, 0.4]
    ref = render(T_ref_wall)
    query = render(np.linalg.inv(T_ref_query) @ T_ref_wall)
    depth = np.full((360, 480), 5.0)  # the wall, seen straight on
    res = verify(query, ref, K, ref_depth=depth, min_inliers=20)
    assert res.ok and res.metric
    np.testing.assert_allclose(res.T_ref_query[:3, 3], T_ref_query[:3, 3], atol=0.03)
    assert _angle_deg(res.T_ref_query[:3, :3].T @ T_ref_query[:3, :3]) < 0.3


def test_bad_k():
    with pytest.raises(ValueError, match="3x3"):
        verify(np.zeros((10, 10), np.uint8), np.zeros((10, 10), np.uint8), np.eye(4))


@pytest.mark.parametrize("features", ["sift", "orb"])
def test_detector_lowers_its_threshold_on_a_veiled_view(features):
    """A textured view is detected as OpenCV's default detector would; the same view veiled (its
    contrast cut to a tenth, as rain or night dims it) falls below one keypoint per
    KEYPOINT_CELL_PX^2 at the default threshold and is detected again, less strictly."""
    import cv2

    from loop_closure.verification import KEYPOINT_CELL_PX, MAX_FEATURES, _detector, extract_features

    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.integers(0, 256, (192, 256)).astype(np.uint8), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
    want = tex.size / KEYPOINT_CELL_PX ** 2
    det = _detector(features, MAX_FEATURES)
    default = det.detect(tex, None)
    assert len(default) >= want
    np.testing.assert_allclose(extract_features(tex, features).pts, [k.pt for k in default])
    veiled = (118 + (tex.astype(np.float32) - 128) * 0.1).astype(np.uint8)
    assert len(det.detect(veiled, None)) < want
    got = extract_features(veiled, features)
    assert len(got) > len(det.detect(veiled, None)) and len(got) >= 0.5 * want
