"""PNG plots: top-down trajectory vs ground truth, error over time. Matplotlib with the Agg backend."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from slam.fileio import atomic_path
from slam.geometry import Trajectory


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def top_down_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two axes of largest extent: x-y for vehicles in ENU, x-z for camera frames (y down)."""
    ext = np.ptp(positions, axis=0)
    a, b = sorted(np.argsort(ext)[-2:])
    return int(a), int(b)


def plot_trajectory_top_down(
    path: Path | str,
    est: Trajectory | None,
    gt: Trajectory | None,
    title: str = "",
    extra: Sequence[tuple[str, Trajectory]] = (),
    links: np.ndarray | None = None,
) -> Path:
    """Draw est and gt seen from above; ``links`` (M, 2, 3) are segments (e.g. place constraints)."""
    plt = _plt()
    ref = gt if gt is not None else est
    assert ref is not None
    a, b = top_down_axes(ref.positions)
    names = "xyz"
    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    if gt is not None:
        ax.plot(gt.positions[:, a], gt.positions[:, b], "k--", lw=1.2, label="ground truth")
    for label, tr in extra:
        ax.plot(tr.positions[:, a], tr.positions[:, b], lw=1.0, alpha=0.8, label=label)
    if est is not None:
        ax.plot(est.positions[:, a], est.positions[:, b], "C3", lw=1.4, label="estimate")
    if links is not None and len(links):
        from matplotlib.collections import LineCollection

        # one artist for all the segments: one ax.plot each made the draw (and the legend's "best"
        # placement, which scans every line) cost ~2 s at 400 constraints
        ax.add_collection(LineCollection([np.asarray(seg)[:, [a, b]] for seg in links], colors="g",
                                         linewidths=0.5, alpha=0.5, label="place constraints"))
        ax.autoscale_view()
    ax.set_xlabel(f"{names[a]} [m]")
    ax.set_ylabel(f"{names[b]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def plot_error_over_time(path: Path | str, timestamps: np.ndarray, errors: np.ndarray, title: str = "",
                         series: Sequence[tuple[str, np.ndarray, np.ndarray]] = ()) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=110)
    t0 = timestamps[0] if len(timestamps) else 0.0
    ax.plot(timestamps - t0, errors, "C3", lw=1.0, label="estimate")
    for label, ts, err in series:
        ax.plot(ts - t0, err, lw=1.0, alpha=0.8, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("translation error [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def _save(fig, path: Path | str) -> Path:
    plt = _plt()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return Path(path)
