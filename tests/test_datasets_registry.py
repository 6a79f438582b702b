"""Sequence resolution: registered names under the data root, LOADER:PATH, clear errors."""

import numpy as np
import pytest

from slam.datasets import registry
from slam.datasets.base import Dataset, Frame
from slam.errors import DatasetNotFoundError, UnknownSequenceError


class _Tiny(Dataset):
    def __init__(self, path, n=3):
        self.path, self.n, self.name = path, n, f"tiny:{path}"

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        return Frame(i, float(i), {"left": np.zeros((4, 4), np.uint8)})

    @property
    def timestamps(self):
        return np.arange(self.n, dtype=float)


@pytest.fixture
def tiny_loader(monkeypatch):
    registry.loaders()  # load the real modules first so ours is added on top
    monkeypatch.setitem(registry._LOADERS, "tiny", registry.LoaderInfo(
        "tiny", _Tiny, "test loader", layout="DIR/left/*.png", url="https://example.org/tiny"))
    monkeypatch.setitem(registry._SEQUENCES, "tiny-day", registry.SequenceInfo(
        "tiny-day", "tiny", "tiny/day", "day"))
    monkeypatch.setitem(registry._SEQUENCES, "tiny-night", registry.SequenceInfo(
        "tiny-night", "tiny", "tiny/night", "night", reference="tiny-day"))


def test_loader_colon_path(tiny_loader, tmp_path):
    ds = registry.open_sequence(f"tiny:{tmp_path}")
    assert isinstance(ds, _Tiny) and ds.path == tmp_path and len(ds) == 3


def test_registered_name_under_data_root_and_env(tiny_loader, tmp_path, monkeypatch):
    (tmp_path / "tiny" / "night").mkdir(parents=True)
    assert registry.open_sequence("tiny-night", root=tmp_path).path == tmp_path / "tiny" / "night"
    monkeypatch.setenv("SLAM_DATA", str(tmp_path))
    assert registry.open_sequence("tiny-night").path == tmp_path / "tiny" / "night"
    assert registry.default_reference("tiny-night") == "tiny-day"


def test_missing_folder_names_layout_and_source(tiny_loader, tmp_path):
    with pytest.raises(DatasetNotFoundError) as e:
        registry.open_sequence("tiny-day", root=tmp_path)
    msg = str(e.value)
    assert str(tmp_path / "tiny" / "day") in msg and "DIR/left/*.png" in msg and "example.org" in msg


def test_unknown_names(tiny_loader):
    with pytest.raises(UnknownSequenceError, match="tiny-day"):
        registry.open_sequence("tiny-dusk")
    with pytest.raises(UnknownSequenceError, match="give a path"):
        registry.open_sequence("tiny:")
