"""Plots of a localization session (matplotlib, Agg): PR curve, score matrix, errors over time,
and the top-down trajectory with place constraints (slam.evaluation.plots)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from slam.fileio import atomic_path

if TYPE_CHECKING:
    from slam.pipeline.outputs import PlaceMatchRecord


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    plt = _plt()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path


def plot_pr_curve(path: Path, precision: np.ndarray, recall: np.ndarray, auc: float, title: str = "") -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 4.5), dpi=110)
    ax.plot(recall, precision, "C0", lw=1.6, label=f"AUC {auc:.3f}")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1.01)
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    ax.set_title(title or "place matches: precision-recall")
    return _save(fig, path)


def plot_score_matrix(path: Path, scores: np.ndarray, matches: Sequence[PlaceMatchRecord], gt_ref: np.ndarray | None = None,
                      title: str = "") -> Path:
    """Scores (M queries x N reference places) as an image, with the chosen matches (accepted green,
    rejected red) and the ground-truth place of each query (white) over it."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 5), dpi=110)
    S = np.asarray(scores, dtype=np.float64)
    # some methods mark impossible cells with the float32 minimum: keep them out of the colour scale
    valid = np.isfinite(S) & (S > np.finfo(np.float32).min / 2)
    lo, hi = (np.percentile(S[valid], [2, 99.8]) if valid.any() else (0.0, 1.0))
    im = ax.imshow(np.where(valid, S, lo).T, aspect="auto", origin="lower", cmap="viridis",
                   interpolation="nearest", vmin=lo, vmax=hi)
    fig.colorbar(im, ax=ax, fraction=0.046, label="score")
    if gt_ref is not None:
        ok = gt_ref >= 0
        ax.plot(np.nonzero(ok)[0], gt_ref[ok], "w.", ms=1.0, alpha=0.6, label="ground-truth place")
    acc = [(m.query_idx, m.ref_idx) for m in matches if m.accepted]
    rej = [(m.query_idx, m.ref_idx) for m in matches if not m.accepted]
    if rej:
        ax.plot(*np.array(rej).T, "r.", ms=1.5, alpha=0.5, label="rejected match")
    if acc:
        ax.plot(*np.array(acc).T, "g.", ms=2.0, label="accepted match")
    ax.set_xlabel("query frame")
    ax.set_ylabel("reference place")
    ax.legend(loc="upper left", fontsize=7, markerscale=4)
    ax.set_title(title or "place-recognition scores")
    return _save(fig, path)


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
