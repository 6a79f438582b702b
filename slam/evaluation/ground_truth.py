"""Place-recognition ground truth given as a file (``slam vpr --ground-truth FILE``).

Three common layouts, told apart by the suffix:

- ``.npy``: VPR-Bench's ``ground_truth_new.npy``, one row ``[query, references]`` per query image
  (an object array, so it is read with ``allow_pickle=True``: load only files you trust);
  ``references`` is one index or a list / array of them.
- ``.npz``: the VPR tutorial's (Schubert et al.) boolean matrices ``GThard`` and / or ``GTsoft``
  (``GT_hard`` / ``GT_soft`` are read too). The tutorial stores them references x queries (one
  column per query); a queries x references matrix is also read when the sizes tell the two
  apart, a square one is taken in the tutorial's layout.
- ``.csv``: ``query,reference`` rows (header optional, several rows per query allowed).

Indices are 0-based positions in the sorted reference / query image lists. Hard truth names the
references a query must find (a query with none cannot be recalled); soft truth (a superset)
the references that are still no false positive when matched. Without soft, soft = hard.
"""

from __future__ import annotations

import csv
import logging
import pickle
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from slam.errors import FileFormatError

log = logging.getLogger(__name__)

FORMS = (".npy (VPR-Bench rows [query, [references]]), .npz (boolean GThard / GTsoft matrices) "
         "or .csv (query,reference rows)")
HARD_KEYS = ("gthard",)  # npz keys after lower-casing and dropping "_": GThard, GT_hard, gt_hard
SOFT_KEYS = ("gtsoft",)


@dataclass(frozen=True)
class PlaceTruth:
    """Which references are correct for which query.

    hard: (Q, R) bool, the references each query must find; soft: (Q, R) bool, superset of hard,
    the references that count as correct when matched; path, form: where it came from.
    """

    hard: np.ndarray
    soft: np.ndarray
    path: Path
    form: str

    @property
    def label(self) -> str:
        """What metrics.json records under ``ground_truth``."""
        return f"{self.path} ({self.form})"

    @property
    def shape(self) -> tuple[int, int]:
        return self.hard.shape

    def crop(self, n_queries: int, n_refs: int) -> "PlaceTruth":
        """The truth of the first n_queries / n_refs frames (``--frames``)."""
        return replace(self, hard=self.hard[:n_queries, :n_refs], soft=self.soft[:n_queries, :n_refs])

    def queries_without_truth(self) -> int:
        return int((~self.hard.any(axis=1)).sum())

    def correct(self, ref_idx: np.ndarray) -> np.ndarray:
        """ref_idx: (Q,) or (Q, k) matched reference indices -> bool like ref_idx: the match is
        in soft truth, and its query has a hard reference to find."""
        ref_idx = np.asarray(ref_idx)
        if ref_idx.shape[0] != self.hard.shape[0]:
            raise ValueError(f"{ref_idx.shape[0]} matches but ground truth for {self.hard.shape[0]} queries")
        rows = np.arange(ref_idx.shape[0]).reshape(-1, *([1] * (ref_idx.ndim - 1)))
        has = self.hard.any(axis=1).reshape(rows.shape)
        return self.soft[rows, ref_idx] & has

    def first_hard(self) -> np.ndarray:
        """(Q,) int64: each query's first hard reference, -1 where it has none (for plots)."""
        return np.where(self.hard.any(axis=1), self.hard.argmax(axis=1), -1).astype(np.int64)


def read_place_truth(path: Path | str, n_queries: int, n_refs: int) -> PlaceTruth:
    """Read a truth file for Q = n_queries query and R = n_refs reference images (see the module
    doc). A FileFormatError names the file and what was expected when it is missing, unreadable,
    of unknown form, or made for other sizes."""
    p = Path(path)
    if not p.is_file():
        raise FileFormatError(p, f"a ground-truth file: {FORMS}", got="no such file")
    suffix = p.suffix.lower()
    readers = {".npy": _read_npy, ".npz": _read_npz, ".csv": _read_csv}
    if suffix not in readers:
        raise FileFormatError(p, f"a ground-truth file: {FORMS}", got=f"suffix {p.suffix or '(none)'}")
    hard, soft, form = readers[suffix](p, n_queries, n_refs)
    soft = soft | hard
    truth = PlaceTruth(hard, soft, p, form)
    if truth.queries_without_truth():
        log.info("%s: %d of %d queries have no true reference", p, truth.queries_without_truth(), n_queries)
    return truth


def _pairs_to_matrix(path: Path, pairs: list[tuple[int, int, int | None]], n_q: int, n_r: int, what: str) -> np.ndarray:
    """pairs: (query, reference, line or None) -> (Q, R) bool; indices checked against the sizes."""
    m = np.zeros((n_q, n_r), dtype=bool)
    for q, r, line in pairs:
        if not (0 <= q < n_q and 0 <= r < n_r):
            raise FileFormatError(path, f"{what} with query indices 0..{n_q - 1} and reference indices "
                                  f"0..{n_r - 1} ({n_q} query and {n_r} reference images)", line,
                                  f"query {q}, reference {r}")
        m[q, r] = True
    return m


def _read_npy(path: Path, n_q: int, n_r: int) -> tuple[np.ndarray, np.ndarray, str]:
    expected = "VPR-Bench rows [query, [references]]"
    try:
        rows = np.load(path, allow_pickle=True)  # VPR-Bench's rows are Python lists: an object array
    except (OSError, ValueError, EOFError, pickle.UnpicklingError) as exc:
        raise FileFormatError(path, f"a readable .npy of {expected}", got=str(exc)) from None
    if not isinstance(rows, np.ndarray) or rows.ndim == 0 or len(rows) != n_q:
        got = f"array of shape {rows.shape}" if isinstance(rows, np.ndarray) else "an .npz archive"
        raise FileFormatError(path, f"{n_q} {expected} (one per query image)", got=got)
    pairs: list[tuple[int, int, int | None]] = []
    for i, row in enumerate(rows):
        try:
            q, refs = row
            q = _index(q)
            refs = [_index(r) for r in np.atleast_1d(np.asarray(refs, dtype=object)).ravel()]
        except (TypeError, ValueError):
            raise FileFormatError(path, expected, got=f"row {i}: {row!r}") from None
        pairs += [(q, r, None) for r in refs]
    m = _pairs_to_matrix(path, pairs, n_q, n_r, expected)
    return m, m.copy(), "VPR-Bench .npy"


def _index(x) -> int:
    """An integer-valued number -> int; anything else is a ValueError."""
    f = float(x)
    if not f.is_integer():
        raise ValueError(x)
    return int(f)


def _read_npz(path: Path, n_q: int, n_r: int) -> tuple[np.ndarray, np.ndarray, str]:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k.lower().replace("_", ""): (k, np.asarray(z[k])) for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise FileFormatError(path, "a readable .npz with boolean GThard / GTsoft matrices", got=str(exc)) from None
    found = {role: arrays[k] for role, keys in (("hard", HARD_KEYS), ("soft", SOFT_KEYS)) for k in keys if k in arrays}
    if not found:
        raise FileFormatError(path, "an .npz with a GThard and / or GTsoft matrix (also GT_hard / GT_soft)",
                              got=f"arrays {', '.join(k for k, _ in arrays.values()) or '(none)'}")
    mats, layout = {}, ""
    for role, (key, a) in found.items():
        if a.shape == (n_r, n_q):  # the tutorial's layout (one column per query); wins when square
            mats[role], layout = a.T != 0, "references x queries"
        elif a.shape == (n_q, n_r):
            mats[role], layout = a != 0, "queries x references"
        else:
            raise FileFormatError(path, f"{key} of shape ({n_r}, {n_q}) (references x queries, the tutorial's "
                                  f"layout) or ({n_q}, {n_r}), for {n_q} query and {n_r} reference images",
                                  got=f"shape {a.shape}")
    hard = mats.get("hard", mats.get("soft"))
    soft = mats.get("soft", hard)
    keys = "/".join(found[r][0] for r in ("hard", "soft") if r in found)
    return hard, soft, f"tutorial .npz {keys}, {layout}"


def _read_csv(path: Path, n_q: int, n_r: int) -> tuple[np.ndarray, np.ndarray, str]:
    expected = "rows 'query,reference' (0-based image indices; header optional)"
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(path, f"a readable text file of {expected}", got=str(exc)) from None
    pairs: list[tuple[int, int, int | None]] = []
    seen_row = False
    for n, cells in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in cells]
        if not any(cells) or cells[0].startswith("#"):
            continue
        try:
            if len(cells) < 2:
                raise ValueError(cells)
            q, r = _index(cells[0]), _index(cells[1])
        except ValueError:
            if not seen_row:  # the first row may be a header
                seen_row = True
                continue
            raise FileFormatError(path, expected, n, ",".join(cells)) from None
        seen_row = True
        pairs.append((q, r, n))
    if not pairs:
        raise FileFormatError(path, expected, got="no pairs")
    m = _pairs_to_matrix(path, pairs, n_q, n_r, expected)
    return m, m.copy(), "csv query,reference pairs"
