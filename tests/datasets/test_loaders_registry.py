"""Every loader of this package registers itself, and `slam datasets` lists loaders and names."""

from __future__ import annotations

import pytest

from slam.datasets import loaders, resolve_spec, sequences
from slam.errors import DatasetError

MINE = {"kitti", "tum", "euroc", "7scenes", "robotcar", "folder"}


def test_loaders_registered_with_layout_and_url():
    got = loaders()
    assert MINE <= set(got)
    for name in MINE:
        info = got[name]
        assert info.needs_path and info.layout and info.description
        assert info.url.startswith("https://") or name == "folder"


def test_loader_path_spec_resolves(tmp_path):
    r = resolve_spec(f"kitti:{tmp_path}")
    assert r.loader.name == "kitti" and r.path == tmp_path
    with pytest.raises(DatasetError, match="give a path"):
        resolve_spec("euroc:")


def test_cli_lists_loaders_and_sequences(capsys, monkeypatch):
    from slam.cli import main

    monkeypatch.setenv("COLUMNS", "250")  # a wide console: rich shortens cells otherwise
    assert main(["datasets"]) == 0
    out = capsys.readouterr().out
    for name in MINE:
        assert name in out
    for name in ("robotcar-day", "robotcar-night", "robotcar-snow", "robotcar-rain"):
        assert name in sequences() and name in out
    assert "robotcar/2014-12-10-18-10-50" in out


def test_registered_kitti_tum_euroc_names_resolve_under_the_data_root(tmp_path):
    """kitti-NN, tum-frX-*, euroc-* open the benchmark's own folder layout under --data-root."""
    from slam.datasets import open_sequence

    from .fixtures import kitti_poses, write_kitti, write_tum
    from .fixtures_euroc import write_euroc

    seq = write_kitti(tmp_path / "kitti" / "sequences" / "05", n=3, poses=None)
    (tmp_path / "kitti" / "poses").mkdir()
    (tmp_path / "kitti" / "poses" / "05.txt").write_text(
        "".join(" ".join(map(str, T[:3].ravel())) + "\n" for T in kitti_poses(3)))
    ds = open_sequence("kitti-05", tmp_path)
    assert ds.name == "kitti-05" and len(ds) == 3 and ds.gt is not None
    assert resolve_spec("kitti-05", tmp_path).path == seq

    write_tum(tmp_path / "tum" / "rgbd_dataset_freiburg1_xyz")
    ds = open_sequence("tum-fr1-xyz", tmp_path)
    assert ds.name == "tum-fr1-xyz" and len(ds) > 0
    assert ds.rig.left.K[0, 0] == 517.3  # Freiburg 1 intrinsics, chosen from the published folder name

    write_euroc(tmp_path / "euroc" / "V1_02_medium")
    ds = open_sequence("euroc-v102", tmp_path)
    assert ds.name == "euroc-v102" and len(ds) == 3

    for name in ("kitti-00", "kitti-10", "euroc-mh01", "euroc-v203", "tum-fr3-office"):
        assert name in sequences()
    with pytest.raises(DatasetError, match="kitti/sequences/00"):
        open_sequence("kitti-00", tmp_path)
