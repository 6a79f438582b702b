"""Contact sheets: a few frames of a sequence, and for the synthetic town the same places under
every condition, tiled into one labelled grey image."""

from __future__ import annotations

import numpy as np

from slam.datasets.base import Dataset


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    out = img.copy()
    cv2.rectangle(out, (0, 0), (min(out.shape[1] - 1, 9 * len(text) + 8), 18), 0, -1)
    cv2.putText(out, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.45, 255, 1, cv2.LINE_AA)
    return out


def _grey(img: np.ndarray) -> np.ndarray:
    import cv2

    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        img = np.clip(img / max(float(img.max()), 1e-9) * 255, 0, 255).astype(np.uint8)
    return img


def contact_sheet(ds: Dataset, frames: int = 4, others: list[Dataset] | None = None, tile_width: int = 384) -> np.ndarray:
    """(rows * h, frames * w) uint8: ``frames`` evenly spaced frames of ``ds`` in the first row, and
    for each dataset in ``others`` (other traversals of the same place, with ground truth) the
    frame nearest to each of those places. Tiles are scaled to ``tile_width`` pixels."""
    import cv2

    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    n = len(ds)
    idx = np.linspace(0, n - 1, frames + 2)[1:-1].round().astype(int) if n > frames else np.arange(n)
    rows = []
    for d in [ds] + list(others or []):
        tiles = []
        for i in idx:
            j = int(i)
            if d is not ds and d.gt is not None and ds.gt is not None:
                j = int(np.argmin(np.linalg.norm(d.gt.positions - ds.gt.positions[i], axis=1)))
            f = d[j]
            img = f.images.get("left", f.images.get("rgb"))
            if img is None:
                img = next(iter(f.images.values()))
            img = _grey(img)
            h = int(round(img.shape[0] * tile_width / img.shape[1]))
            img = cv2.resize(img, (tile_width, h), interpolation=cv2.INTER_AREA)
            tiles.append(_label(img, f"{d.name} #{j}"))
        rows.append(np.hstack(tiles))
    return np.vstack(rows)
