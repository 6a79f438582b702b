"""TUM RGB-D loader on generated sequences (and the shared fr1/xyz ground-truth file)."""

from __future__ import annotations

import numpy as np
import pytest

from slam.datasets import open_sequence
from slam.datasets.common import BadFrameError
from slam.datasets.tum import FREIBURG, open_tum
from slam.errors import DatasetError, DatasetNotFoundError, FileFormatError
from slam.trajectory_io import read_tum

from .fixtures import TUM_T0, shared, write_tum


def test_association_depth_units_and_gt(tmp_path):
    root = write_tum(tmp_path / "rgbd_dataset_freiburg1_xyz", n=4)
    ds = open_sequence(f"tum:{root}")
    assert len(ds) == 3 and ds.unmatched_rgb == 1  # the 2nd colour image has no depth
    np.testing.assert_allclose(ds.timestamps, TUM_T0 + np.array([0, 2, 3]) / 30.0)
    assert ds.rig.left.fx == 517.3 and ds.rig.left.cy == 255.3 and ds.rig.left.distorted
    f = ds[1]  # colour image 2
    d = f.images["depth"]
    assert d.dtype == np.float32 and d[0, 0] == 0.0
    assert d[10, 10] == pytest.approx(1.2, abs=1e-6)  # 6000 / 5000
    assert f.images["rgb"].shape == (480, 640, 3)
    # ground truth at 100 Hz with x = t - t0: the nearest sample is within 5 ms
    assert len(ds.gt) == 3
    np.testing.assert_allclose(ds.gt.positions[:, 0], ds.timestamps - TUM_T0, atol=0.0051)
    assert np.all(np.abs(ds.gt.positions[:, 0] - (ds.timestamps - TUM_T0)) > 0)  # associated, not copied


def test_freiburg_from_name_option_and_override(tmp_path):
    root = write_tum(tmp_path / "rgbd_dataset_freiburg3_office", n=2, gt=False)
    ds = open_tum(root)
    assert ds.rig.left.fx == FREIBURG["fr3"][0] and not ds.rig.left.distorted and ds.gt is None
    assert open_tum(root, freiburg="fr2").rig.left.fx == 520.9
    assert open_tum(root, camera=(500, 501, 320, 240)).rig.left.fy == 501


def test_real_groundtruth_file_is_associated(tmp_path):
    src = shared("trajectories") / "freiburg1_xyz-groundtruth.txt"
    if not src.is_file():
        pytest.skip(f"shared data not found: {src}")
    ref = read_tum(src)
    root = write_tum(tmp_path / "fr1_xyz", n=3, gt=False, t0=float(ref.timestamps[100]) + 0.003)
    (root / "groundtruth.txt").symlink_to(src)
    ds = open_tum(root)
    j = np.searchsorted(ref.timestamps, ds.timestamps[0])
    near = j if abs(ref.timestamps[j] - ds.timestamps[0]) < abs(ref.timestamps[j - 1] - ds.timestamps[0]) else j - 1
    np.testing.assert_array_equal(ds.gt.poses[0], ref.poses[near])


def test_missing_calibration_and_files(tmp_path):
    root = write_tum(tmp_path / "my_kinect_run", n=2)
    with pytest.raises(DatasetError, match=r"my_kinect_run.*freiburg"):
        open_tum(root)
    (root / "depth.txt").unlink()
    with pytest.raises(DatasetError, match="depth.txt"):
        open_tum(root, freiburg="fr1")
    with pytest.raises(DatasetNotFoundError, match="cvg.cit.tum.de"):
        open_sequence(f"tum:{tmp_path / 'none'}")


def test_truncated_and_non_monotonic_lists(tmp_path):
    root = write_tum(tmp_path / "fr1_x", n=3)
    rgb = root / "rgb.txt"
    lines = rgb.read_text().splitlines()
    rgb.write_text("\n".join(lines[:-1] + [lines[-1].split()[0]]) + "\n")
    with pytest.raises(FileFormatError, match=r"rgb.txt:6"):
        open_tum(root)
    rgb.write_text("\n".join(lines[:3] + [lines[4], lines[3], lines[5]]) + "\n")
    with pytest.raises(FileFormatError, match=r"rgb.txt:5.*increasing"):
        open_tum(root)


def test_unreadable_depth(tmp_path):
    root = write_tum(tmp_path / "fr1_x", n=4)
    bad = sorted((root / "depth").iterdir())[1]
    bad.write_bytes(b"nope")
    with pytest.raises(BadFrameError, match=bad.name):
        open_tum(root)[1]
    ds = open_tum(root, on_bad_frame="skip")
    assert [f.index for f in ds] == [0, 2] and ds.skipped[0].path == bad
