"""PNG plots of a place-recognition run: the PR curve, and the score matrix with the matches
(the DeepSeqSLAM paper's Fig. 1 style). Matplotlib, Agg backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam.evaluation.place import PRCurve
from slam.evaluation.plots import _plt
from slam.fileio import atomic_path


def plot_pr_curve(path: Path | str, curve: PRCurve, title: str = "") -> Path:
    """Precision over recall (recall over all queries)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 4.5), dpi=110)
    ax.plot(curve.recall, curve.precision, "C0-", lw=1.5)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall (correct accepted / all queries)")
    ax.set_ylabel("precision")
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=9)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def plot_score_matrix(path: Path | str, scores: np.ndarray | None, ref_idx: np.ndarray, correct: np.ndarray | None,
                      gt_idx: np.ndarray, n_ref: int, title: str = "", query_idx: np.ndarray | None = None,
                      labels: tuple[str, str] = ("correct top-1", "wrong top-1")) -> Path:
    """scores: (M, N) or None (too large: matches only); gt_idx: (M,) true place of each query
    (-1: none); ref_idx: the matches, of queries ``query_idx`` (default 0..M-1); correct: bool per
    match, drawn as ``labels`` (good, bad), or None (the matches are drawn unjudged). A session
    marks its accepted / rejected matches this way, ``slam vpr`` its correct / wrong top-1."""
    plt = _plt()
    ref_idx = np.asarray(ref_idx)
    m = len(gt_idx) if scores is None else len(scores)
    fig, ax = plt.subplots(figsize=(6, 5.5), dpi=110)
    if scores is not None:
        # Recognizers mark impossible cells (a sequence running off the reference) with huge
        # negative scores; leave them blank rather than stretch the colour scale.
        s = np.where(np.isfinite(scores) & (scores > -1e30), scores, np.nan)
        lo, hi = np.nanpercentile(s, [1, 99.5]) if np.isfinite(s).any() else (0, 1)
        im = ax.imshow(s.T, origin="lower", aspect="auto", cmap="viridis", vmin=lo, vmax=hi,
                       extent=(-0.5, m - 0.5, -0.5, n_ref - 0.5), interpolation="nearest")
        fig.colorbar(im, ax=ax, fraction=0.046, label="score (higher = more alike)")
    gt_idx = np.asarray(gt_idx)
    ok = gt_idx >= 0
    if ok.any():
        ax.plot(np.arange(len(gt_idx))[ok], gt_idx[ok], "w-", lw=0.6, alpha=0.6, label="ground truth")
    q = np.arange(len(ref_idx)) if query_idx is None else np.asarray(query_idx)
    ms = max(1.0, 8.0 / np.sqrt(max(1, m / 100)))
    if correct is None:
        ax.plot(q, ref_idx, "o", ms=ms, mfc="none", mec="orange", mew=0.6, label="top-1 (no ground truth)")
    else:
        correct = np.asarray(correct, bool)
        ax.plot(q[correct], ref_idx[correct], "o", ms=ms, mfc="none", mec="lime", mew=0.6, label=labels[0])
        ax.plot(q[~correct], ref_idx[~correct], "x", ms=ms, color="red", mew=0.6, label=labels[1])
    ax.set_xlim(-0.5, m - 0.5)
    ax.set_ylim(-0.5, n_ref - 0.5)
    ax.set_xlabel("query frame")
    ax.set_ylabel("reference frame")
    ax.legend(loc="upper left", fontsize=7, framealpha=0.6)
    ax.set_title(title, fontsize=9)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)
    return Path(path)
