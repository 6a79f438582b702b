"""Atomic file writes: a reader never sees a half-written file, a crash loses nothing old."""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from slam.errors import FileFormatError


# What np.load raises on a damaged .npz / .npy (truncated, garbage, a member missing): a product
# that fails so is recomputed, not trusted
NPZ_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile)


def default_cache_dir() -> Path:
    """Where derived data that is costly to rebuild is kept between runs (descriptors, the generated
    town): ``$SLAM_CACHE``, else ``~/.cache/deepseqslam``."""
    env = os.environ.get("SLAM_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "deepseqslam"


@contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates 0600 files; give results the usual permissions (0666 minus the umask).
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_text(path: Path | str, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def atomic_write_bytes(path: Path | str, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_json(path: Path | str, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def text_lines(path: Path | str, comment: str | None = "#", what: str = "text file") -> Iterator[tuple[int, str]]:
    """(1-based line number, stripped line) of the non-empty, non-comment lines of ``path``.
    A missing or binary file is a FileFormatError naming it and the ``what`` expected."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FileFormatError(path, f"an existing {what}") from None
    except UnicodeDecodeError:
        raise FileFormatError(path, f"a {what}, found binary data") from None
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or (comment and line.startswith(comment)):
            continue
        yield n, line


def parse_floats(path: Path, n: int, line: str, count: int | None, what: str, sep: str | None = None,
                 min_count: int | None = None) -> "np.ndarray":
    """The numbers of one line of ``path`` (line number n) as a float64 array: exactly ``count``
    (or at least ``min_count``), all finite; else a FileFormatError naming the file and line."""
    import numpy as np  # here: this module is imported by the CLI at start-up

    parts = [p.strip() for p in line.split(sep)] if sep else line.replace(",", " ").split()
    if count is not None and len(parts) != count:
        raise FileFormatError(path, f"{count} numbers per row ({what}), found {len(parts)}", n, line)
    if min_count is not None and len(parts) < min_count:
        raise FileFormatError(path, f"at least {min_count} numbers per row ({what}), found {len(parts)}", n, line)
    try:
        vals = np.array([float(p) for p in parts], dtype=np.float64)
    except ValueError:
        raise FileFormatError(path, f"numbers ({what})", n, line) from None
    if not np.all(np.isfinite(vals)):
        raise FileFormatError(path, f"finite numbers ({what})", n, line)
    return vals
