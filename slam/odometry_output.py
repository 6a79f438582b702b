"""Files written by ``slam odometry`` (see slam.odometry_run): trajectory, per-step log, metrics, plots."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from slam.datasets.base import Dataset
from slam.fileio import atomic_write_json, atomic_write_text
from slam.trajectory_io import write_kitti, write_tum

if TYPE_CHECKING:
    from slam.odometry_run import OdometryResult


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return f"array{v.shape}" if v.size > 16 else v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def write_outputs(result: "OdometryResult", dataset: Dataset, out: Path, params: dict[str, Any], plots: bool = True) -> None:
    out.mkdir(parents=True, exist_ok=True)
    files = result.files
    files["tum"] = write_tum(out / "trajectory.tum", result.trajectory)
    files["kitti"] = write_kitti(out / "trajectory.kitti", result.trajectory, out / "times.txt")
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["frame", "timestamp", "ok", "inliers", "keyframe", "message"])
    for fid, t, s in zip(result.trajectory.frame_ids, result.trajectory.timestamps, result.steps):
        w.writerow([int(fid), f"{t:.9f}", int(s.ok), s.inliers, int(s.keyframe), s.message])
    files["steps"] = atomic_write_text(out / "steps.csv", buf.getvalue())
    files["config"] = atomic_write_json(out / "odometry.json", {
        "sequence": dataset.name, "source": result.source, "params": {k: _jsonable(v) for k, v in params.items()},
        "frames": result.frames, "frames_ok": result.frames_ok, "fps": result.fps})
    if result.metrics is None:
        return
    files["metrics"] = atomic_write_json(out / "metrics.json", result.metrics)
    ev = getattr(result, "_evaluation", None)
    if plots and ev is not None:
        from slam.evaluation.plots import plot_error_over_time, plot_trajectory_top_down

        pd = out / "plots"
        pd.mkdir(exist_ok=True)
        title = f"{dataset.name}: {result.source} ({result.align})"
        files["plot_trajectory"] = plot_trajectory_top_down(pd / "trajectory.png", ev.est_aligned, ev.gt_matched, title)
        files["plot_ate"] = plot_error_over_time(pd / "ate_over_time.png", ev.gt_matched.timestamps, ev.ate_errors, title)
