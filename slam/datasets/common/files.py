"""File helpers of the loaders: images read with OpenCV, text and csv parsing with line-numbered
errors (slam.errors.FileFormatError), required files and folders, timestamp checks."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from slam.errors import DatasetError, DatasetNotFoundError, FileFormatError
from slam.fileio import parse_floats, text_lines  # noqa: F401  (re-exported: the loaders read text through them)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff")


class BadFrameError(DatasetError):
    """One frame's file is missing or cannot be decoded."""

    def __init__(self, path: Path | str, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = Path(path)
        self.reason = reason


# ---------------------------------------------------------------- images


def read_image(path: Path, mode: str = "unchanged") -> np.ndarray:
    """Read one image with OpenCV. mode: ``grey`` (H, W) uint8, ``colour`` (H, W, 3) RGB uint8 (the
    order of every colour image a Frame holds; OpenCV decodes BGR), ``unchanged`` (as stored, e.g.
    uint16 depth). Raises BadFrameError naming the file."""
    import cv2

    flags = {"grey": cv2.IMREAD_GRAYSCALE, "colour": cv2.IMREAD_COLOR, "unchanged": cv2.IMREAD_UNCHANGED}[mode]
    if not path.is_file():
        raise BadFrameError(path, "image file is missing")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise BadFrameError(path, "cannot decode the image (corrupt, truncated or not an image)")
    if mode == "colour":
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def list_images(folder: Path, suffixes: Sequence[str] = IMAGE_SUFFIXES) -> list[Path]:
    """Image files of a folder, sorted by name (zero-padded names sort in time order)."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)


# ---------------------------------------------------------------- text files


def require_dir(path: Path, layout: str, url: str) -> Path:
    if not path.is_dir():
        raise DatasetNotFoundError(path, layout, url)
    return path


def require_file(path: Path, what: str, layout: str, url: str = "") -> Path:
    """A file the dataset cannot do without; a DatasetError naming it, the layout and the source."""
    if not path.is_file():
        msg = f"missing {what}: {path}; expected layout: {layout}"
        if url:
            msg += f"; the dataset is published at {url}"
        raise DatasetError(msg)
    return path




@dataclass
class CsvTable:
    """A csv file with a header: column name -> values, and the 1-based line of each row."""

    path: Path
    columns: list[str]
    rows: list[list[str]]
    lines: list[int]

    def __len__(self) -> int:
        return len(self.rows)

    def floats(self, names: Sequence[str]) -> np.ndarray:
        """(N, len(names)) float64 of the named columns; a bad cell names its line."""
        idx = [self.columns.index(c) for c in names]
        try:  # fast path; the row loop below only runs to name the bad line
            out = np.array([[row[i] for i in idx] for row in self.rows], dtype=np.float64).reshape(-1, len(idx))
            if np.all(np.isfinite(out)):
                return out
        except ValueError:
            pass
        out = np.empty((len(self.rows), len(idx)))
        for r, (row, n) in enumerate(zip(self.rows, self.lines)):
            try:
                out[r] = [float(row[i]) for i in idx]
            except ValueError:
                raise FileFormatError(self.path, f"numbers in columns {', '.join(names)}", n, ",".join(row)) from None
            if not np.all(np.isfinite(out[r])):
                raise FileFormatError(self.path, f"finite numbers in columns {', '.join(names)}", n, ",".join(row))
        return out

    def ints(self, name: str) -> np.ndarray:
        """(N,) int64 of one column (exact for microsecond / nanosecond timestamps)."""
        i = self.columns.index(name)
        out = np.empty(len(self.rows), np.int64)
        for r, (row, n) in enumerate(zip(self.rows, self.lines)):
            try:
                out[r] = int(row[i])
            except ValueError:
                raise FileFormatError(self.path, f"an integer in column {name!r}", n, ",".join(row)) from None
        return out


def read_csv(path: Path, required: Sequence[str], header_hint: str, strip_hash: bool = True) -> CsvTable:
    """A comma-separated file whose first line is a header naming at least ``required`` columns.

    Column names are compared after stripping spaces and a leading ``#`` (EuRoC writes
    ``#timestamp [ns]``). A row with another number of cells than the header (a truncated file)
    is a FileFormatError naming its line.
    """
    lines = list(text_lines(path, comment=None))
    if not lines:
        raise FileFormatError(path, f"a header line {header_hint!r}, the file is empty")
    n0, head = lines[0]
    cols = [c.strip() for c in head.split(",")]
    if strip_hash and cols and cols[0].startswith("#"):
        cols[0] = cols[0][1:].strip()
    missing = [c for c in required if c not in cols]
    if missing:
        raise FileFormatError(path, f"a header {header_hint!r} (missing {', '.join(missing)})", n0, head)
    rows, nums = [], []
    for n, line in lines[1:]:
        if line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")] if " " in line or "\t" in line else line.split(",")
        if len(cells) != len(cols):
            raise FileFormatError(path, f"{len(cols)} comma-separated values as in the header", n, line)
        rows.append(cells)
        nums.append(n)
    return CsvTable(path, cols, rows, nums)


def check_increasing(path: Path, timestamps: np.ndarray, what: str = "timestamps",
                     lines: Sequence[int] | None = None) -> None:
    """Raise a FileFormatError at the first timestamp that does not increase strictly."""
    t = np.asarray(timestamps)
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        line = None if lines is None else int(lines[k])
        raise FileFormatError(path, f"strictly increasing {what}; entry {k + 1} has {t[k]!r} after {t[k - 1]!r}",
                              line)


def depth_to_metres(raw: np.ndarray, path: Path, units_per_metre: float, invalid: int | None = None) -> np.ndarray:
    """uint16 depth image -> float32 metres with 0 for invalid pixels."""
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise BadFrameError(path, f"expected a 16-bit single-channel depth image, got {raw.dtype} {raw.shape}")
    d = raw.astype(np.float32) / np.float32(units_per_metre)
    if invalid is not None:
        d[raw == invalid] = 0.0
    return d

