"""KITTI odometry loader: the shared snippet and generated sequences, good and bad."""

from __future__ import annotations

import numpy as np
import pytest

from slam.datasets import open_sequence
from slam.datasets.common import BadFrameError
from slam.datasets.kitti import open_kitti
from slam.errors import DatasetError, DatasetNotFoundError, FileFormatError
from slam.trajectory_io import read_kitti

from .fixtures import KITTI_P0, KITTI_P1, KITTI_P2, KITTI_P3, KITTI_TR, kitti_poses, shared, write_kitti

SNIPPET = shared("kitti-snippet-1")


@pytest.fixture
def snippet():
    if not SNIPPET.is_dir():
        pytest.skip(f"shared data not found: {SNIPPET}")
    return open_sequence(f"kitti:{SNIPPET}")


def test_snippet_frames_rig_and_gt(snippet):
    ds = snippet
    assert len(ds) == 51
    # baseline = -P1[0,3] / P1[0,0] of calib.txt (KITTI sequences 04-12)
    assert ds.rig.baseline == pytest.approx(379.8145 / 707.0912, abs=1e-9)
    assert ds.rig.T_left_right[0, 3] == pytest.approx(0.53715065, abs=1e-6)
    np.testing.assert_allclose(ds.rig.left.K, KITTI_P0[:, :3])
    assert (ds.rig.left.width, ds.rig.left.height) == (1226, 370)
    np.testing.assert_allclose(np.diff(ds.timestamps), 0.1)  # no times.txt: 10 Hz
    ref = read_kitti(SNIPPET / "poses.txt")
    np.testing.assert_array_equal(ds.gt.poses, ref.poses)
    np.testing.assert_array_equal(ds.gt.frame_ids, np.arange(51))
    f = ds[50]
    assert f.images["left"].shape == (370, 1226) and f.images["left"].dtype == np.uint8
    assert f.images["right"].shape == (370, 1226)
    np.testing.assert_array_equal(f.gt_pose, ref.poses[50])
    assert f.points is None and f.timestamp == pytest.approx(5.0)


def test_generated_sequence(tmp_path):
    root = write_kitti(tmp_path / "sequences" / "07", n=4)
    ds = open_kitti(root)
    assert len(ds) == 4 and ds.name == "07"
    np.testing.assert_allclose(ds.timestamps, 0.103 * np.arange(4))
    np.testing.assert_allclose(ds.gt.poses, kitti_poses(4), atol=1e-12)
    f = ds[2]
    assert f.images["left"].shape == (24, 64)
    np.testing.assert_allclose(f.points, [[12.0, 1.0, -1.5], [5.0, -2.0, 0.5]], atol=1e-6)
    assert f.points.dtype == np.float64
    assert ds.read_velodyne(2).shape == (2, 4)
    np.testing.assert_allclose(ds.T_cam_velo[:3], KITTI_TR)


def test_bare_calib_rows_and_alt_dirs(tmp_path):
    root = write_kitti(tmp_path / "s", n=3, named_calib=False, grey_dirs=("image_l", "image_r"), times=False,
                       velodyne=False)
    ds = open_kitti(root)
    assert ds.rig.baseline == pytest.approx(-KITTI_P1[0, 3] / KITTI_P1[0, 0])
    np.testing.assert_allclose(ds.timestamps, [0.0, 0.1, 0.2])
    assert ds[0].points is None


def test_colour_pair_gt_is_cam2(tmp_path):
    root = write_kitti(tmp_path / "s", n=3, colour=True)
    ds = open_kitti(root, colour=True)
    img = ds[1].images["left"]
    assert img.shape == (24, 64, 3) and img.dtype == np.uint8
    t2 = np.linalg.solve(KITTI_P2[:, :3], KITTI_P2[:, 3])
    t3 = np.linalg.solve(KITTI_P3[:, :3], KITTI_P3[:, 3])
    assert ds.rig.baseline == pytest.approx(np.linalg.norm(t2 - t3))
    T_c0_c2 = np.eye(4)
    T_c0_c2[:3, 3] = -t2
    np.testing.assert_allclose(ds.gt.poses, kitti_poses(3) @ T_c0_c2, atol=1e-12)


def test_benchmark_poses_folder(tmp_path):
    root = write_kitti(tmp_path / "dataset" / "sequences" / "03", n=3, poses=None)
    (tmp_path / "dataset" / "poses").mkdir()
    (tmp_path / "dataset" / "poses" / "03.txt").write_text(
        "".join(" ".join(map(str, T[:3].ravel())) + "\n" for T in kitti_poses(3)))
    ds = open_kitti(root)
    assert ds.poses_file.name == "03.txt"
    np.testing.assert_allclose(ds.gt.poses, kitti_poses(3))


def test_no_poses_means_no_gt(tmp_path):
    ds = open_kitti(write_kitti(tmp_path / "s", n=2, poses=None))
    assert ds.gt is None and ds[0].gt_pose is None


def test_missing_folder_names_layout_and_url(tmp_path):
    with pytest.raises(DatasetNotFoundError, match="cvlibs"):
        open_sequence(f"kitti:{tmp_path / 'nope'}")


def test_missing_calibration(tmp_path):
    root = write_kitti(tmp_path / "s", n=2)
    (root / "calib.txt").unlink()
    with pytest.raises(DatasetError, match="calib.txt"):
        open_kitti(root)


def test_calib_without_p1(tmp_path):
    root = write_kitti(tmp_path / "s", n=2)
    (root / "calib.txt").write_text("P0: " + " ".join(["1"] * 12) + "\n")
    with pytest.raises(FileFormatError, match=r"calib.txt.*P1"):
        open_kitti(root)


def test_truncated_poses_file(tmp_path):
    root = write_kitti(tmp_path / "s", n=3)
    lines = (root / "poses.txt").read_text().splitlines()
    (root / "poses.txt").write_text("\n".join(lines[:2] + [lines[2][:40]]) + "\n")
    with pytest.raises(FileFormatError, match=r"poses.txt:3"):
        open_kitti(root)
    (root / "poses.txt").write_text("\n".join(lines[:2]) + "\n")
    with pytest.raises(FileFormatError, match=r"poses.txt.*3 poses"):
        open_kitti(root)


def test_non_monotonic_times(tmp_path):
    root = write_kitti(tmp_path / "s", n=3)
    (root / "times.txt").write_text("0.0\n0.2\n0.1\n")
    with pytest.raises(FileFormatError, match=r"times.txt.*increasing"):
        open_kitti(root)


def test_unreadable_image_raise_and_skip(tmp_path):
    root = write_kitti(tmp_path / "s", n=4)
    bad = root / "image_1" / "000002.png"
    bad.write_bytes(b"\x89PNG broken")
    ds = open_kitti(root)
    with pytest.raises(BadFrameError, match="000002.png"):
        ds[2]
    skip = open_kitti(root, on_bad_frame="skip")
    got = [f.index for f in skip]
    assert got == [0, 1, 3]
    assert [(s.index, s.path.name) for s in skip.skipped] == [(2, "000002.png")]
    assert [f.index for f in skip] == [0, 1, 3] and len(skip.skipped) == 1  # reported once


def test_missing_image_raise_and_skip(tmp_path):
    root = write_kitti(tmp_path / "s", n=4)
    (root / "image_1" / "000001.png").unlink()
    with pytest.raises(BadFrameError, match=r"image_1/000001.png"):
        open_kitti(root)
    ds = open_kitti(root, on_bad_frame="skip")
    assert len(ds) == 3 and ds.skipped[0].index == 1
    # gt stays aligned with the kept frames
    np.testing.assert_allclose(ds[1].gt_pose, kitti_poses(4)[2])
    np.testing.assert_allclose(ds.timestamps, 0.103 * np.array([0, 2, 3]))


def test_bad_policy_value(tmp_path):
    with pytest.raises(DatasetError, match="on_bad_frame"):
        open_kitti(write_kitti(tmp_path / "s", n=2), on_bad_frame="ignore")
