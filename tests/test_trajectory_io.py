import numpy as np
import pytest

from slam.errors import FileFormatError
from slam.geometry import Trajectory, from_rotvec
from slam.trajectory_io import read_euroc, read_kitti, read_tum, write_euroc, write_kitti, write_tum


def _random_traj(n=20, seed=0) -> Trajectory:
    rng = np.random.default_rng(seed)
    poses = np.stack([from_rotvec(rng.normal(size=3) * 0.5, rng.normal(size=3) * 10) for _ in range(n)])
    return Trajectory(1000.0 + np.arange(n) * 0.1, poses)


@pytest.mark.parametrize("fmt", ["tum", "kitti", "euroc"])
def test_round_trip(tmp_path, fmt):
    tr = _random_traj()
    p = tmp_path / f"t.{fmt}"
    if fmt == "tum":
        write_tum(p, tr)
        back = read_tum(p)
    elif fmt == "kitti":
        write_kitti(p, tr, tmp_path / "times.txt")
        back = read_kitti(p, tmp_path / "times.txt")
    else:
        write_euroc(p, tr)
        back = read_euroc(p)
    np.testing.assert_allclose(back.poses, tr.poses, atol=1e-6)
    np.testing.assert_allclose(back.timestamps, tr.timestamps, atol=1e-6)


def test_kitti_without_times_is_10hz(tmp_path):
    tr = _random_traj(5)
    write_kitti(tmp_path / "p.txt", tr)
    back = read_kitti(tmp_path / "p.txt")
    np.testing.assert_allclose(back.timestamps, np.arange(5) * 0.1)


def test_malformed_row_names_file_and_line(tmp_path):
    p = tmp_path / "bad.tum"
    p.write_text("# header\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n")
    with pytest.raises(FileFormatError) as e:
        read_tum(p)
    msg = str(e.value)
    assert "bad.tum:3" in msg and "8 numbers" in msg


def test_non_numeric_and_empty_and_backwards(tmp_path):
    p = tmp_path / "nan.txt"
    p.write_text("1 0 0 0 0 0 x 0 0 0 0 0\n")
    with pytest.raises(FileFormatError, match=r"nan.txt:1: expected numbers"):
        read_kitti(p)
    e = tmp_path / "empty.tum"
    e.write_text("# nothing here\n")
    with pytest.raises(FileFormatError, match="none"):
        read_tum(e)
    b = tmp_path / "back.tum"
    b.write_text("2.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n")
    with pytest.raises(FileFormatError, match="non-decreasing timestamps"):
        read_tum(b)


def test_kitti_times_count_mismatch(tmp_path):
    tr = _random_traj(4)
    write_kitti(tmp_path / "p.txt", tr)
    (tmp_path / "times.txt").write_text("0\n0.1\n")
    with pytest.raises(FileFormatError, match="4 timestamps"):
        read_kitti(tmp_path / "p.txt", tmp_path / "times.txt")


def test_euroc_non_finite_row_names_the_file_and_line(tmp_path):
    p = tmp_path / "gt.csv"
    p.write_text("#timestamp,x,y,z,qw,qx,qy,qz\n1000000000,1,2,3,1,0,0,0\n2000000000,1,2,3,nan,nan,nan,nan\n")
    with pytest.raises(FileFormatError, match=r"gt.csv:3: expected finite numbers"):  # scipy's zero-norm error before
        read_euroc(p)


def test_euroc_quaternion_is_w_first(tmp_path):
    p = tmp_path / "gt.csv"
    # 90 deg about z: w = x? no: q = (w=cos45, x=0, y=0, z=sin45)
    c = np.cos(np.pi / 4)
    p.write_text(f"#timestamp,x,y,z,qw,qx,qy,qz\n1000000000,1,2,3,{c},0,0,{c}\n2000000000,1,2,3,1,0,0,0\n")
    tr = read_euroc(p)
    np.testing.assert_allclose(tr.poses[0][:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(tr.timestamps, [1.0, 2.0])
