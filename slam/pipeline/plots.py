"""Plots of a localization session beside the place-recognition ones (``slam.evaluation.place_plots``:
PR curve, score matrix) and the top-down trajectory (``slam.evaluation.plots``): errors over time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam.evaluation.plots import _plt, _save


def plot_errors(path: Path, timestamps: np.ndarray, fused: np.ndarray, odometry: np.ndarray | None,
                claimed: np.ndarray | None, title: str = "") -> Path:
    """Translation error over time of the fused (map frame) and odometry-only (se3-aligned) poses;
    shaded where the system claimed to be localized."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=110)
    t = timestamps - timestamps[0]
    ax.plot(t, fused, "C3", lw=1.2, label="fused (map frame)")
    if odometry is not None:
        ax.plot(t, odometry, "C0", lw=1.0, alpha=0.8, label="odometry only (se3-aligned)")
    if claimed is not None and claimed.any():
        ymax = np.nanmax(np.concatenate([fused, odometry if odometry is not None else fused]))
        ax.fill_between(t, 0, ymax if np.isfinite(ymax) else 1.0, where=claimed, color="g", alpha=0.08,
                        step="mid", label="claims localized")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("translation error [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "error over time")
    return _save(fig, path)
