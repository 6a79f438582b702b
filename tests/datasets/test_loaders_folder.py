"""Image-folder loader: sorted images with optional times, poses, GPS and intrinsics."""

from __future__ import annotations

import numpy as np
import pytest

from slam.datasets import open_sequence
from slam.datasets.common import BadFrameError
from slam.datasets.folder import open_folder
from slam.errors import DatasetError, DatasetNotFoundError, FileFormatError

from .fixtures import write_folder


def test_plain_folder(tmp_path):
    ds = open_sequence(f"folder:{write_folder(tmp_path / 'walk', n=3, ext='jpg')}")
    assert len(ds) == 3 and ds.rig is None and ds.gt is None and ds.gps_track() == []
    np.testing.assert_allclose(ds.timestamps, [0, 1, 2])  # 1 Hz by default
    f = ds[2]
    assert f.images["rgb"].shape == (30, 40, 3) and f.images["rgb"].dtype == np.uint8
    assert open_folder(tmp_path / "walk", rate_hz=4.0).timestamps[2] == 0.5
    assert open_folder(tmp_path / "walk", grey=True)[0].images["left"].shape == (30, 40)


def test_times_kitti_poses_intrinsics(tmp_path):
    root = write_folder(tmp_path / "f", n=4, times=True, poses="kitti", intrinsics=True)
    ds = open_folder(root)
    np.testing.assert_allclose(ds.timestamps, [0, 0.5, 1.0, 1.5])
    np.testing.assert_allclose(ds.gt.positions[:, 0], [0, 1, 2, 3])
    K = ds.rig.left.K
    assert (K[0, 0], K[1, 1], K[0, 2], K[1, 2]) == (50, 51, 20, 15)
    assert (ds.rig.left.width, ds.rig.left.height) == (40, 30)


def test_tum_poses_are_associated(tmp_path):
    ds = open_folder(write_folder(tmp_path / "f", n=3, times=True, poses="tum"), max_diff=0.02)
    np.testing.assert_allclose(ds.gt.positions[:, 0], [0, 2, 4])
    assert len(open_folder(tmp_path / "f", max_diff=0.005).gt or []) == 0


def test_gps_latlon_and_xy(tmp_path):
    ds = open_folder(write_folder(tmp_path / "a", n=3, gps="latlon"))
    track = ds.gps_track()
    assert len(track) == 3 and track[0].latlon == (51.75, -1.25)
    np.testing.assert_allclose(track[0].position, 0, atol=1e-6)
    # 0.0002 deg of latitude north is ~22.3 m (1 deg ~ 111.25 km at 51.75 N)
    assert track[2].position[1] == pytest.approx(22.25, abs=0.1) and abs(track[2].position[0]) < 1e-3
    assert ds[1].gps is track[1]
    xy = open_folder(write_folder(tmp_path / "b", n=3, gps="xy"))
    np.testing.assert_allclose(xy[2].gps.position, [6.0, -2.0, 0.0])


def test_bad_inputs(tmp_path):
    with pytest.raises(DatasetNotFoundError):
        open_sequence(f"folder:{tmp_path / 'none'}")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no .png"):
        open_folder(tmp_path / "empty")
    root = write_folder(tmp_path / "f", n=3, times=True, gps="xy")
    (root / "times.txt").write_text("0\n2\n1\n")
    with pytest.raises(FileFormatError, match=r"times.txt.*increasing"):
        open_folder(root)
    (root / "times.txt").unlink()
    (root / "gps.csv").write_text("timestamp,x,y\n0,1,2\n1,3\n")
    with pytest.raises(FileFormatError, match=r"gps.csv:3"):
        open_folder(root)
    (root / "gps.csv").write_text("time,north,east\n0,1,2\n")
    with pytest.raises(FileFormatError, match=r"gps.csv:1"):
        open_folder(root)
    (root / "gps.csv").unlink()
    (root / "poses.txt").write_text("1 2 3\n")
    with pytest.raises(FileFormatError, match=r"poses.txt.*TUM.*KITTI"):
        open_folder(root)
    (root / "poses.txt").unlink()
    (root / "intrinsics.txt").write_text("50 50 20\n")
    with pytest.raises(FileFormatError, match=r"intrinsics.txt:1"):
        open_folder(root)
    (root / "intrinsics.txt").unlink()
    (root / "img_0001.png").write_bytes(b"xx")
    with pytest.raises(BadFrameError, match="img_0001.png"):
        open_folder(root)[1]
    ds = open_folder(root, on_bad_frame="skip")
    assert [f.index for f in ds] == [0, 2] and ds.skipped[0].path.name == "img_0001.png"
