"""Run one odometry source over a dataset: adapt Frames into ``source.step`` calls, chain the
relative motions into a trajectory, evaluate it against ground truth, and write the outputs.

Outputs in ``output_dir`` (all atomic): ``trajectory.tum``, ``trajectory.kitti`` (+ ``times.txt``),
``steps.csv`` (per frame: ok, inliers, keyframe, message), ``odometry.json`` (source, params), and
when the dataset has ground truth ``metrics.json`` and ``plots/``.

Source-specific wiring (the frontend never sees a Dataset):
- ``dataset``: fed with the dataset's own odometry (``vo_trajectory()``, e.g. RobotCar vo.csv)
  unless the params give ``trajectory_timestamps``/``trajectory_poses``, or ``path`` (+ ``format``
  tum | kitti | euroc, default tum, and ``times`` for KITTI files) of a trajectory file of the
  left camera's poses (as KITTI's and TUM's ground truth are).
- ``gps``: fed with ``dataset.gps_track()`` unless the params give ``track_timestamps``.
  ``mono`` with ``scale_from=gps`` gets the same track (its metric scale).
- offline sources (``source.offline``, e.g. ``colmap``): every frame is passed to ``step`` (which
  only buffers it), then ``finish()`` gives the steps of all frames at once.
Trajectories are of the body frame: T_body_prev_curr = T_body_left T_left_prev_curr T_body_left^-1.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from frontend.base import OdometryStep
from slam.datasets.base import Dataset
from slam.errors import ConfigError, TrajectoryError
from slam.geometry import Trajectory

log = logging.getLogger(__name__)

MONOCULAR_SOURCES = {"mono", "colmap"}  # scale unobservable: evaluate with sim3


def scale_free(source_name: str, params: dict[str, Any] | None = None) -> bool:
    """Are the source's steps in arbitrary units? A monocular source without a metric
    ``scale_from`` (mono's depth / gps options)."""
    return source_name in MONOCULAR_SOURCES and not (params or {}).get("scale_from")


@dataclass
class OdometryResult:
    """trajectory: (N,) poses T_world_body with world = the first frame's body; steps: per frame."""

    source: str
    trajectory: Trajectory
    steps: list[OdometryStep]
    fps: float
    align: str
    metrics: dict[str, Any] | None = None
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def frames(self) -> int:
        return len(self.steps)

    @property
    def frames_ok(self) -> int:
        return int(sum(s.ok for s in self.steps))


def source_params(dataset: Dataset, source_name: str, params: dict[str, Any]) -> dict[str, Any]:
    """The keyword parameters for ``source_name``, completed with what the dataset provides."""
    p = dict(params)
    if source_name == "dataset" and "path" in p:
        from slam.trajectory_io import read_trajectory

        traj = read_trajectory(p.pop("path"), p.pop("format", "tum"), p.pop("times", None))
        p["trajectory_timestamps"], p["trajectory_poses"] = traj.timestamps, traj.poses
    elif source_name == "dataset" and "trajectory_poses" not in p:
        vo = getattr(dataset, "vo_trajectory", None)  # optional loader feature (RobotCar)
        traj = vo() if callable(vo) else None
        if traj is None:
            raise ConfigError(f"{dataset.name}: the dataset ships no odometry; give the 'dataset' source "
                              "path= and format= (a trajectory file) in odometry.params")
        p["trajectory_timestamps"], p["trajectory_poses"] = traj.timestamps, traj.poses
    mono_gps = source_name == "mono" and p.get("scale_from") == "gps"  # metric scale from the GPS track
    if (source_name == "gps" or mono_gps) and "track_timestamps" not in p:
        fixes = dataset.gps_track()
        if not fixes:
            raise ConfigError(f"{dataset.name}: the dataset has no GPS; the '{source_name}' source"
                              f"{' with scale_from=gps' if mono_gps else ''} needs a GPS track")
        p["track_timestamps"] = np.array([f.timestamp for f in fixes])
        p["track_positions"] = np.stack([f.position for f in fixes])
        if source_name == "gps":
            p.setdefault("sigma", np.stack([f.sigma for f in fixes]))
    return p


def _to_body(step: OdometryStep, T_body_left: np.ndarray) -> OdometryStep:
    if np.allclose(T_body_left, np.eye(4)):
        return step
    from frontend.geometry_utils import inverse_pose, transform_information

    T = T_body_left @ step.T_prev_curr @ inverse_pose(T_body_left)
    info = transform_information(step.information, T_body_left) if step.ok else step.information
    return OdometryStep(T, info, step.ok, step.inliers, step.keyframe, step.message)


def run_odometry(dataset: Dataset, source_name: str, params: dict[str, Any] | None = None, output_dir: Path | str | None = None,
                 indices: Sequence[int] | None = None, progress: Callable[[int, int], None] | None = None,
                 plots: bool = True) -> OdometryResult:
    """Run ``source_name`` over ``dataset`` (or the frames ``indices``) and write the outputs.

    progress(done, total) is called after each frame (the CLI draws a progress bar with it).
    """
    from frontend.registry import available_sources, create_source

    if source_name not in available_sources():
        raise ConfigError(f"unknown odometry source {source_name!r}; available: {', '.join(available_sources())}")
    idx = list(range(len(dataset))) if indices is None else list(indices)
    if len(idx) == 0:
        raise ConfigError(f"{dataset.name}: no frames to run odometry on")
    try:
        source = create_source(source_name, dataset.rig, **source_params(dataset, source_name, params or {}))
    except (TypeError, ValueError, KeyError, ImportError) as exc:  # ImportError: an optional extra is missing
        raise ConfigError(f"odometry source {source_name!r}: {exc}") from exc
    offline = bool(getattr(source, "offline", False))
    steps: list[OdometryStep] = []
    stamps = np.empty(len(idx))
    t0 = time.perf_counter()
    for k, i in enumerate(idx):
        frame = dataset[i]
        stamps[k] = frame.timestamp
        steps.append(source.step(frame.timestamp, frame.images, frame.points))
        if progress is not None:
            progress(k + 1, len(idx))
    if offline:
        steps = source.finish()  # type: ignore[attr-defined]
        if len(steps) != len(idx):
            raise RuntimeError(f"offline source {source_name} returned {len(steps)} steps for {len(idx)} frames")
    elapsed = time.perf_counter() - t0
    T_body_left = dataset.rig.T_body_left if dataset.rig is not None else np.eye(4)
    steps = [_to_body(s, T_body_left) for s in steps]
    rel = np.stack([s.T_prev_curr for s in steps[1:]]) if len(steps) > 1 else np.zeros((0, 4, 4))
    traj = Trajectory.from_relative(stamps, rel)
    traj.frame_ids = np.asarray(idx)
    align = "sim3" if source_name in MONOCULAR_SOURCES else "se3"
    result = OdometryResult(source_name, traj, steps, len(idx) / max(elapsed, 1e-9), align)
    result.metrics = evaluate(result, dataset)
    if output_dir is not None:
        from slam.odometry_output import write_outputs

        write_outputs(result, dataset, Path(output_dir), params or {}, plots)
    return result


def _orthonormal(traj: Trajectory) -> Trajectory:
    """Project rotations onto SO(3): some datasets store slightly non-orthonormal matrices (7-Scenes),
    which evo rejects; long products of relative poses drift off SO(3) in the last digits too."""
    U, _, Vt = np.linalg.svd(traj.poses[:, :3, :3])
    P = traj.poses.copy()
    P[:, :3, :3] = U @ Vt
    return Trajectory(traj.timestamps, P, traj.frame_ids)


def evaluate(result: OdometryResult, dataset: Dataset) -> dict[str, Any] | None:
    """metrics.json content (eval-traj keys + frames, frames_ok, fps, source, align), or None w/o GT."""
    if dataset.gt is None or len(dataset.gt) < 3:
        return None
    from slam.evaluation.trajectory import evaluate_trajectory

    try:
        ev = evaluate_trajectory(_orthonormal(result.trajectory), _orthonormal(dataset.gt), result.align, max_diff=1e-3)
    except TrajectoryError as exc:
        log.warning("%s: no metrics: %s", dataset.name, exc)
        return None
    result._evaluation = ev  # type: ignore[attr-defined]  # for the plots
    m = ev.metrics.to_json()
    m.update(frames=result.frames, frames_ok=result.frames_ok, fps=round(result.fps, 3), source=result.source,
             align=result.align, sequence=dataset.name)
    return m
