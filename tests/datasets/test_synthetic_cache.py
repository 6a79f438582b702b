"""The generated town kept between processes (``slam.datasets.synthetic.cache``): the kept world and
sky are the built ones array for array, a damaged file is rebuilt (and said so), and the cache can
be turned off."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from slam.datasets.synthetic import cache, world
from slam.datasets.synthetic.conditions import sky_panorama


def _arrays(obj, prefix=""):
    """Every array inside a (nested) dataclass / list, by path."""
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            yield from _arrays(getattr(obj, f.name), f"{prefix}.{f.name}")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from _arrays(v, f"{prefix}[{i}]")
    elif isinstance(obj, np.ndarray):
        yield prefix, obj


@pytest.mark.timeout(300)
def test_the_kept_town_is_the_built_one(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("SLAM_CACHE", str(tmp_path))
    monkeypatch.delenv("SLAM_SYNTHETIC_CACHE", raising=False)
    world.build_world.cache_clear()
    built = world.build_world(3)  # nothing kept yet: built and written
    path = cache.cache_file("world", 3)
    assert path.exists() and path.parent == tmp_path / "synthetic"
    world.build_world.cache_clear()
    kept = world.build_world(3)  # as a new process would: read
    assert kept is not built
    a, b = dict(_arrays(built)), dict(_arrays(kept))
    assert a.keys() == b.keys() and len(a) > 10
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    sky = sky_panorama(3, "rain")
    np.testing.assert_array_equal(sky, pickle.loads(cache.cache_file("sky", 3, "rain").read_bytes()))
    np.testing.assert_array_equal(sky, sky_panorama(3, "rain"))  # read back

    path.write_bytes(b"not a pickle")
    world.build_world.cache_clear()
    with caplog.at_level("WARNING"):
        again = world.build_world(3)
    assert "unreadable" in caplog.text and str(path) in caplog.text
    np.testing.assert_array_equal(again.segments.p0, built.segments.p0)
    assert isinstance(pickle.loads(path.read_bytes()), world.World)  # written again, whole
    world.build_world.cache_clear()


def test_a_new_generator_version_replaces_the_old_files(tmp_path, monkeypatch):
    """Files of the same sky made by another version of the generator (another digest) are removed
    when the current one is written; other skies stay."""
    monkeypatch.setenv("SLAM_CACHE", str(tmp_path))
    monkeypatch.delenv("SLAM_SYNTHETIC_CACHE", raising=False)
    folder = tmp_path / "synthetic"
    folder.mkdir()
    stale = folder / "sky-2-snow-0123456789abcdef.pkl"
    other = folder / "sky-2-rain-0123456789abcdef.pkl"
    longer = folder / "sky-2-snow-extra-0123456789abcdef.pkl"  # another key, not a version of this one
    for f in (stale, other, longer):
        f.write_bytes(b"x")
    sky_panorama(2, "snow")
    assert cache.cache_file("sky", 2, "snow").exists()
    assert not stale.exists() and other.exists() and longer.exists()


def test_the_cache_can_be_turned_off(tmp_path, monkeypatch):
    monkeypatch.setenv("SLAM_CACHE", str(tmp_path))
    monkeypatch.setenv("SLAM_SYNTHETIC_CACHE", "0")
    sky_panorama(1, "night")
    assert not (tmp_path / "synthetic").exists()
