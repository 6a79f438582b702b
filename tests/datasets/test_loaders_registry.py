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
