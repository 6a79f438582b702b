"""Stereo VO on the KITTI snippet: accuracy, honest failure on black frames, unrectified input."""

from __future__ import annotations

import numpy as np
import pytest

from frontend.base import CameraModel, StereoRig
from frontend.registry import create_source
from frontend_data import KITTI, ate, chain, kitti_frames, kitti_rig, need


@pytest.fixture(scope="module")
def kitti():
    need(KITTI)
    return kitti_frames(KITTI)


def test_stereo_kitti_snippet_ate(kitti):
    frames, gt = kitti
    src = create_source("stereo", kitti_rig())
    steps = [src.step(t, im) for t, im in frames]
    assert all(s.ok for s in steps)
    assert np.allclose(steps[0].T_prev_curr, np.eye(4))
    est = chain(steps)
    assert ate(est, gt) < 1.0
    # Metric scale: path length within 3 % of the ground truth's.
    L = lambda P: np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1).sum()
    assert abs(L(est) / L(gt) - 1) < 0.03
    for s in steps[1:]:
        assert s.inliers >= 25
        assert np.all(np.linalg.eigvalsh(s.information) > 0)  # a real, positive definite information
        assert np.allclose(s.information, s.information.T)


def test_stereo_black_frames_fail_and_recover(kitti):
    frames, gt = kitti
    frames = frames[:20]
    black = {"left": np.zeros_like(frames[0][1]["left"]), "right": np.zeros_like(frames[0][1]["right"])}
    seq = frames[:8] + [(frames[7][0] + 0.01 * (k + 1), black) for k in range(5)] + frames[8:]
    src = create_source("stereo", kitti_rig())
    steps = [src.step(t, im) for t, im in seq]
    assert all(s.ok for s in steps[:8])
    for s in steps[8:13]:
        assert not s.ok and np.all(s.information == 0)
        assert "dark" in s.message
    assert not steps[13].ok  # re-initialisation: the motion since the loss is unknown
    assert all(s.ok for s in steps[14:])  # and tracking is back
    # The steps after recovery are as accurate as before.
    rel_err = [np.linalg.norm((np.linalg.inv(np.linalg.inv(gt[k - 1]) @ gt[k]) @ steps[k + 5].T_prev_curr)[:3, 3])
               for k in range(9, 20)]
    assert max(rel_err) < 0.1


def test_stereo_blank_and_noise_never_confident():
    rig = kitti_rig() if KITTI.exists() else StereoRig(CameraModel.from_params(700, 700, 600, 180, 1226, 370),
                                                       CameraModel.from_params(700, 700, 600, 180, 1226, 370),
                                                       np.diag([1.0, 1, 1, 1]) + np.eye(4, k=3) * 0.5)
    src = create_source("stereo", rig)
    rng = np.random.default_rng(0)
    grey = np.full((rig.left.height, rig.left.width), 128, np.uint8)
    assert not src.step(0.0, {"left": grey, "right": grey}).ok  # textureless
    # Independent noise in every frame: nothing trackable, must not report a confident pose.
    for k in range(3):
        a = rng.integers(0, 255, grey.shape, dtype=np.uint8)
        b = rng.integers(0, 255, grey.shape, dtype=np.uint8)
        s = src.step(0.1 * (k + 1), {"left": a, "right": b})
        # ok only as the very first (initialising) frame, which claims no motion and no information.
        assert not s.ok or (np.allclose(s.T_prev_curr, np.eye(4)) and not s.information.any())


def _distort(img: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """The raw image a camera with ``dist`` would have taken of the rectified image ``img``."""
    import cv2

    h, w = img.shape
    uv = np.stack(np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32)), -1).reshape(-1, 1, 2)
    und = cv2.undistortPoints(uv, K, dist, P=K).reshape(h, w, 2)
    return cv2.remap(img, und[..., 0], und[..., 1], cv2.INTER_LINEAR)


def test_stereo_unrectified_distorted_rig(kitti):
    frames, gt = kitti
    frames, gt = frames[:15], gt[:15]
    rig = kitti_rig()
    dist = np.array([-0.12, 0.03, 0.0, 0.0, 0.0])
    raw = [(t, {k: _distort(v, rig.left.K, dist) for k, v in im.items()}) for t, im in frames]
    cam = CameraModel(rig.left.K, rig.left.width, rig.left.height, dist)
    raw_rig = StereoRig(cam, cam, rig.T_left_right, rectified=False)
    src = create_source("stereo", raw_rig)
    assert src.rectifier is not None
    steps = [src.step(t, im) for t, im in raw]
    assert all(s.ok for s in steps)
    assert ate(chain(steps), gt) < 0.5
