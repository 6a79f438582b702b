"""7-Scenes loader: the shared RedKitchen copy and generated frames."""

from __future__ import annotations

import numpy as np
import pytest

from slam.datasets import open_sequence
from slam.datasets.common import BadFrameError
from slam.datasets.sevenscenes import open_sevenscenes
from slam.errors import DatasetError, DatasetNotFoundError, FileFormatError

from .fixtures import sevenscenes_pose, shared, write_sevenscenes

KITCHEN = shared("7scenes-redkitchen")


def test_redkitchen_intrinsics_depth_units_and_poses():
    if not KITCHEN.is_dir():
        pytest.skip(f"shared data not found: {KITCHEN}")
    import cv2

    ds = open_sequence(f"7scenes:{KITCHEN}")
    assert len(ds) == 500
    np.testing.assert_allclose(ds.rig.left.K, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    assert (ds.rig.left.width, ds.rig.left.height) == (640, 480) and not ds.rig.is_stereo
    # every 2nd frame of a 30 Hz recording: timestamps from the file numbers
    np.testing.assert_allclose(ds.timestamps[:3], [0.0, 2 / 30, 4 / 30])
    assert ds.timestamps[-1] == pytest.approx(998 / 30)
    f = ds[10]
    raw = cv2.imread(str(KITCHEN / "frame-000020.depth.png"), cv2.IMREAD_UNCHANGED)
    d = f.images["depth"]
    assert d.dtype == np.float32 and d.shape == (480, 640)
    valid = raw != 65535
    np.testing.assert_allclose(d[valid], raw[valid] / 1000.0, rtol=1e-6)
    assert np.all(d[~valid] == 0)
    assert 0.3 < np.median(d[d > 0]) < 5.0  # a kitchen, in metres
    assert f.images["rgb"].shape == (480, 640, 3)
    np.testing.assert_allclose(f.gt_pose, np.loadtxt(KITCHEN / "frame-000020.pose.txt"))
    assert len(ds.gt) == 500


def test_generated_frames(tmp_path):
    root = write_sevenscenes(tmp_path / "seq-01", numbers=(0, 2, 4, 6))
    ds = open_sevenscenes(root)
    assert len(ds) == 4 and ds.name == "seq-01"
    np.testing.assert_allclose(ds.timestamps, np.array([0, 2, 4, 6]) / 30.0)
    f = ds[2]
    d = f.images["depth"]
    assert d[0, 0] == 0.0 and d[0, 1] == 0.0  # 65535 and 0 are both invalid
    assert d[5, 5] == pytest.approx(1.04)
    np.testing.assert_allclose(f.gt_pose, sevenscenes_pose(4))
    np.testing.assert_allclose(ds.gt.poses, np.stack([sevenscenes_pose(n) for n in (0, 2, 4, 6)]))


def test_jpg_and_default_intrinsics(tmp_path):
    ds = open_sevenscenes(write_sevenscenes(tmp_path / "s", intrinsics=False, colour_ext="jpg"))
    assert ds.rig.left.fx == 585.0 and ds.rig.left.cx == 320.0
    assert ds[0].images["rgb"].shape == (480, 640, 3)


def test_missing_folder_and_empty_folder(tmp_path):
    with pytest.raises(DatasetNotFoundError, match="microsoft"):
        open_sequence(f"7scenes:{tmp_path / 'none'}")
    (tmp_path / "scene" / "seq-01").mkdir(parents=True)
    with pytest.raises(DatasetError, match="seq-01"):
        open_sevenscenes(tmp_path / "scene")


def test_truncated_pose_file(tmp_path):
    root = write_sevenscenes(tmp_path / "s")
    p = root / "frame-000002.pose.txt"
    p.write_text("\n".join(p.read_text().splitlines()[:3]) + "\n")
    with pytest.raises(FileFormatError, match="frame-000002.pose.txt"):
        open_sevenscenes(root)


def test_bad_intrinsics(tmp_path):
    root = write_sevenscenes(tmp_path / "s")
    (root / "camera-intrinsics.txt").write_text("585 0 320\n0 585\n")
    with pytest.raises(FileFormatError, match=r"camera-intrinsics.txt:2"):
        open_sevenscenes(root)


def test_unreadable_and_missing_depth(tmp_path):
    root = write_sevenscenes(tmp_path / "s")
    (root / "frame-000002.depth.png").write_bytes(b"garbage")
    ds = open_sevenscenes(root)
    with pytest.raises(BadFrameError, match="frame-000002.depth.png"):
        ds[1]
    skip = open_sevenscenes(root, on_bad_frame="skip")
    assert [f.index for f in skip] == [0, 2]
    assert skip.skipped[0].path.name == "frame-000002.depth.png"
    (root / "frame-000004.depth.png").unlink()
    with pytest.raises(BadFrameError, match="frame-000004.depth.png"):
        open_sevenscenes(root)


def test_redkitchen_depth_and_poses_agree():
    """Depth of frame 0 moved by the poses (camera-to-world) predicts the depth seen in frame 50:
    right units and pose direction give ~1 cm, an inverted pose ~30 cm."""
    if not KITCHEN.is_dir():
        pytest.skip(f"shared data not found: {KITCHEN}")
    ds = open_sequence(f"7scenes:{KITCHEN}")
    a, b = ds[0], ds[25]
    K = ds.rig.left.K
    d = a.images["depth"][::4, ::4]
    v, u = np.mgrid[0:480:4, 0:640:4]
    m = d > 0
    z = d[m]
    P = np.c_[(u[m] - K[0, 2]) * z / K[0, 0], (v[m] - K[1, 2]) * z / K[1, 1], z, np.ones_like(z)].T

    def median_residual(T_a, T_b):
        Q = np.linalg.inv(T_b) @ T_a @ P
        uq = K[0, 0] * Q[0] / Q[2] + K[0, 2]
        vq = K[1, 1] * Q[1] / Q[2] + K[1, 2]
        ok = (Q[2] > 0.1) & (uq >= 0) & (uq < 639) & (vq >= 0) & (vq < 479)
        db = b.images["depth"][vq[ok].round().astype(int), uq[ok].round().astype(int)]
        return float(np.median(np.abs(db[db > 0] - Q[2][ok][db > 0])))

    assert median_residual(a.gt_pose, b.gt_pose) < 0.02
    assert median_residual(np.linalg.inv(a.gt_pose), np.linalg.inv(b.gt_pose)) > 0.1
