"""Writing a session's results: the run folder, trajectories, place matches, metrics, plots."""

from __future__ import annotations

import csv
import io
import logging
import os
import re
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Sequence

import numpy as np

from slam.fileio import atomic_write_json, atomic_write_text
from slam.geometry import Trajectory
from slam.trajectory_io import write_kitti, write_tum

log = logging.getLogger(__name__)


def safe_name(spec: str) -> str:
    """A folder name for a sequence spec (``nordland:../data/winter`` -> ``nordland_data_winter``)."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", spec.replace("..", "")).strip("_.")
    return s or "sequence"


# What a session writes into its folder (files, and plots/ with its .png): a rerun into the same
# ``--output`` replaces them all, so no file of the earlier run stays beside the new ones
SESSION_OUTPUTS = ("config.yaml", "frames.csv", "map.json", "metrics.json", "place_matches.csv", "report.html",
                   "trajectory.tum", "trajectory.kitti", "trajectory.kitti.times", "trajectory_odometry_only.tum",
                   "trajectory_odometry_only.kitti", "trajectory_odometry_only.kitti.times", "plots/*.png")


def clear_previous_run(out: Path, names: tuple[str, ...]) -> None:
    """Remove the outputs (glob patterns ``names``) of an earlier run in ``out`` (one with a
    metrics.json): a run that writes fewer of them (no ground truth, fewer frames) must not leave
    the old ones beside its own. Only those names go; anything else in the folder stays."""
    if not (out / "metrics.json").exists():
        return
    gone = [p for pat in names for p in out.glob(pat) if p.is_file()]
    for p in gone:
        p.unlink()
    if gone:
        log.info("%s: replaced the earlier run's %d output files", out, len(gone))


def make_run_dir(root: Path | str, sequence: str, output: Path | str | None = None) -> Path:
    """``output`` if given, else ``root/<sequence>/<UTC timestamp>/`` with ``root/<sequence>/latest``
    pointing at it (the link is replaced atomically)."""
    if output is not None:
        out = Path(output)
        out.mkdir(parents=True, exist_ok=True)
        clear_previous_run(out, SESSION_OUTPUTS)
        return out
    base = Path(root) / safe_name(sequence)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    out = base / stamp
    n = 1
    while out.exists():  # two runs in the same second
        out = base / f"{stamp}-{n}"
        n += 1
    out.mkdir(parents=True)
    link = base / "latest"
    tmp = base / f".latest.{os.getpid()}"
    try:
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(out.name)
        os.replace(tmp, link)
    except OSError as exc:  # e.g. a file system without symlinks: the run itself is still fine
        log.warning("could not update %s: %s", link, exc)
    return out


def write_trajectories(out: Path, traj: Trajectory, stem: str = "trajectory") -> list[Path]:
    """``stem.tum`` and ``stem.kitti`` (+ ``stem.kitti.times``, KITTI files carry no clock)."""
    tum = write_tum(out / f"{stem}.tum", traj)
    times = out / f"{stem}.kitti.times"
    kitti = write_kitti(out / f"{stem}.kitti", traj, times)
    return [tum, kitti, times]


@dataclass
class PlaceMatchRecord:
    """One row of place_matches.csv: what the recognizer said for a query frame and what was done."""

    query_idx: int
    timestamp: float
    ref_idx: int
    score: float
    accepted: bool  # used as a constraint in the graph
    verified: bool  # geometric verification succeeded
    reason: str  # why accepted / rejected
    gt_distance_m: float = float("nan")  # distance between the two frames' ground truths
    correct: bool | None = None  # gt_distance within the place tolerance (None without GT)


def write_place_matches(path: Path, records: Sequence[PlaceMatchRecord]) -> Path:
    buf = io.StringIO()
    names = [f.name for f in fields(PlaceMatchRecord)]
    w = csv.DictWriter(buf, fieldnames=names)
    w.writeheader()
    for r in records:
        row = asdict(r)
        row["score"] = f"{r.score:.6g}"
        row["timestamp"] = f"{r.timestamp:.6f}"
        row["gt_distance_m"] = "" if not np.isfinite(r.gt_distance_m) else f"{r.gt_distance_m:.3f}"
        row["correct"] = "" if r.correct is None else int(r.correct)
        row["accepted"] = int(r.accepted)
        row["verified"] = int(r.verified)
        w.writerow(row)
    return atomic_write_text(path, buf.getvalue())


def write_frames(path: Path, trace, ev) -> Path:
    """frames.csv: per frame the state, backend session, claim, marginal sigma and (with ground
    truth) the online pose's errors."""
    from slam.evaluation.reloc import pose_errors

    t = r = None
    if ev.gt_map is not None:
        t, r = pose_errors(trace.online, ev.gt_map)
    lines = ["frame,timestamp,state,session,claimed,sigma_m,trans_err_m,rot_err_deg"]
    for k in range(len(trace.timestamps)):
        st, ses = trace.state[k]
        te = "" if t is None or not np.isfinite(t[k]) else f"{t[k]:.3f}"
        re_ = "" if r is None or not np.isfinite(r[k]) else f"{r[k]:.2f}"
        sg = "" if not np.isfinite(trace.sigma[k]) else f"{trace.sigma[k]:.3f}"
        lines.append(f"{k},{trace.timestamps[k]:.6f},{st},{ses},{int(trace.claimed[k])},{sg},{te},{re_}")
    return atomic_write_text(path, "\n".join(lines) + "\n")


KEY_METRICS = ("ate_rmse_m", "ate_rmse_odometry_only_m", "reloc_recall", "reloc_precision", "pr_auc",
               "time_to_first_reloc_frames", "frames", "seconds", "fps", "position_input", "odometry",
               "place_recognition", "descriptor", "ds")


def time_table(stage_seconds: dict) -> tuple[str, list[str], list[list]]:
    """The report's "time per stage" table from metrics.json's ``stage_seconds``."""
    rows = []
    for part, stages in stage_seconds.items():
        for name, v in stages.items():
            v = v if isinstance(v, dict) else {"seconds": v}
            rows.append([part, name, v.get("seconds"), v.get("thread_cpu_seconds", ""), v.get("calls", ""),
                         v.get("ms_per_call", "")])
    return ("Time per stage (wall seconds; the stage's own thread's CPU seconds beside them)",
            ["part", "stage", "seconds", "thread CPU s", "calls", "ms per call"], rows)


def write_session(run_dir: Path, query: str, reference: str, smap, cfg, trace, ev, metrics: dict) -> dict[str, Path]:
    """Every output of ``slam run`` but metrics.json into ``run_dir`` (the session writes that
    last, once, with the time these took); returns name -> path."""
    from slam.evaluation.plots import plot_trajectory_top_down
    from slam.evaluation.place_plots import plot_pr_curve, plot_score_matrix
    from slam.pipeline.plots import plot_errors
    from slam.report import Figure, write_report

    files: dict[str, Path] = {}
    ts = trace.timestamps
    ok = np.all(np.isfinite(ev.fused.reshape(len(ev.fused), -1)), axis=1)
    if ok.any():
        tr = Trajectory(ts[ok], ev.fused[ok])
        files["trajectory.tum"], files["trajectory.kitti"], _ = write_trajectories(run_dir, tr)
    write_trajectories(run_dir, Trajectory(ts, trace.local), "trajectory_odometry_only")
    files["place_matches.csv"] = write_place_matches(run_dir / "place_matches.csv", trace.records)
    files["frames.csv"] = write_frames(run_dir / "frames.csv", trace, ev)
    atomic_write_json(run_dir / "map.json", {"map_dir": str(Path(smap.dir).resolve()), "reference": reference,
                                             "note": "the map is kept in its own folder and reused by later runs"})
    figs: list = []
    if cfg.slam.output.plots:
        plots = run_dir / "plots"
        gt = None if ev.gt_map is None else Trajectory(ts, ev.gt_map)
        extra = [("map (reference keyframes)", Trajectory(np.arange(len(smap.poses), dtype=float), smap.poses))]
        if ev.odo_aligned is not None:
            extra.append(("odometry only (se3-aligned)", Trajectory(ts[: len(ev.odo_aligned)], ev.odo_aligned)))
        links = np.array([[ev.fused[r.query_idx, :3, 3], smap.poses[r.ref_idx, :3, 3]] for r in trace.records
                          if r.accepted and ok[r.query_idx]]).reshape(-1, 2, 3)
        est = Trajectory(ts[ok], ev.fused[ok]) if ok.any() else None
        if est is not None or gt is not None:
            p = plot_trajectory_top_down(plots / "trajectory.png", est, gt, f"{query} in the map of {reference}", extra, links)
            figs.append(Figure("Fused trajectory (map frame) vs ground truth; green: accepted place constraints", p))
        if ev.fused_err is not None:
            p = plot_errors(plots / "errors.png", ts, ev.fused_err, ev.odo_err, trace.claimed,
                            "translation error over time")
            figs.append(Figure("Error over time (shaded: the system claims to be localized)", p))
        if ev.pr is not None:
            p = plot_pr_curve(plots / "pr_curve.png", ev.pr, f"place matches ({metrics.get('place_recognition')}, "
                              f"ds={metrics.get('ds')}): AUC {float(metrics.get('pr_auc') or 0.0):.3f}")
            figs.append(Figure("Precision-recall of the place matches over their confidence", p))
        if ev.score_matrix is not None:
            recs = trace.records
            gt_idx = ev.gt_ref_idx if ev.gt_ref_idx is not None else np.full(len(ev.score_matrix), -1)
            p = plot_score_matrix(plots / "score_matrix.png", ev.score_matrix, np.array([r.ref_idx for r in recs], int),
                                  np.array([r.accepted for r in recs], bool), gt_idx, ev.score_matrix.shape[1],
                                  "place-recognition scores", np.array([r.query_idx for r in recs], int),
                                  ("accepted match", "rejected match"))
            figs.append(Figure("Score matrix (query x reference) with matches and ground truth", p))
        for f in figs:
            files[f"plots/{f.path.name}"] = f.path
    metrics["checks"] = {label: passed for label, passed in ev.checks}
    if cfg.slam.output.report:
        sub = (f"query {query} ({len(ts)} frames) in the map of {reference}; odometry {metrics.get('odometry')}, "
               f"place recognition {metrics.get('place_recognition')} (ds {metrics.get('ds')}), descriptor "
               f"{metrics.get('descriptor')}; results in {run_dir}")
        shown = {k: v for k, v in metrics.items()
                 if k not in ("events", "checks", "reloc_at_radius", "map_stages_run", "stage_seconds")}
        for key, r in (metrics.get("reloc_at_radius") or {}).items():
            shown[f"reloc recall / precision @ {key}"] = f"{r['recall']:.3f} / {r['precision']:.3f}"
        files["report.html"] = write_report(run_dir / "report.html", f"slam run: {query}", sub, shown, KEY_METRICS,
                                            figs, cfg.to_yaml(), ev.checks, [time_table(metrics.get("stage_seconds") or {})])
    return files
