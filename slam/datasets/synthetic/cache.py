"""The generated town kept between processes: a seed's world (wall textures, the ground map) takes
~4 s to build and a condition's sky ~0.6 s, in every process that renders it, for the very same
arrays. They are pickled under ``$SLAM_CACHE/synthetic`` (``slam.fileio.default_cache_dir``), keyed
by what they are made of: the seed (and condition) and a digest of this package's source, so any
change to the generator makes new files instead of reading stale ones. ``SLAM_SYNTHETIC_CACHE=0``
turns it off. Writing a file removes those of the same seed (and condition) made by other
versions of the generator. A file that does not read is rebuilt and written again (with a warning); a cache
folder that cannot be written only costs the rebuild, said once per process.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import pickle
from pathlib import Path
from typing import Callable, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")
_OFF = ("0", "off", "false", "no")
_warned: set[str] = set()


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """sha256 (16 hex) of this package's source files and the versions of the libraries whose
    numbers the town is made of (numpy's random streams, scipy's FFT, OpenCV's resampling): the
    generator's version, so a cache shared between environments never serves another one's town."""
    import cv2
    import numpy
    import scipy

    h = hashlib.sha256(f"numpy {numpy.__version__} scipy {scipy.__version__} cv2 {cv2.__version__}".encode())
    for f in sorted(Path(__file__).parent.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _stem(kind: str, key: tuple) -> str:
    return f"{kind}-{'-'.join(str(k) for k in key)}"


def cache_file(kind: str, *key) -> Path:
    from slam.fileio import default_cache_dir

    return default_cache_dir() / "synthetic" / f"{_stem(kind, key)}-{code_digest()}.pkl"


def _prune(path: Path, stem: str) -> None:
    """Remove the files of the same thing (``stem``) made by other versions of the generator (~72 MB
    a world): only the current digest can ever be read again."""
    for old in path.parent.glob(f"{stem}-*.pkl"):
        if old != path and len(old.name) == len(path.name):  # the same key with another 16-hex digest
            try:
                old.unlink()
            except OSError:
                pass


def cached(kind: str, key: tuple, build: Callable[[], T]) -> T:
    """``build()``, or what an earlier process kept of it for (kind, key) and this source."""
    if os.environ.get("SLAM_SYNTHETIC_CACHE", "1").strip().lower() in _OFF:
        return build()
    path = cache_file(kind, *key)
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except FileNotFoundError:
        pass
    except Exception as exc:  # noqa: BLE001 - a damaged or foreign file: never trusted, rebuilt
        log.warning("%s: unreadable (%s: %s); built again", path, type(exc).__name__, exc)
    obj = build()
    from slam.fileio import atomic_write_bytes

    try:
        atomic_write_bytes(path, pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))
        _prune(path, _stem(kind, key))
    except (OSError, pickle.PicklingError, TypeError) as exc:  # kept or not, the town is built
        if str(path.parent) not in _warned:
            _warned.add(str(path.parent))
            log.warning("synthetic town cache %s cannot be written (%s): the town is built in every process", path.parent, exc)
    return obj
