"""Running an odometry source over a traversal into a chain of body-frame steps (both sessions).

The mapping session runs the whole reference at once through the frontend engineer's
``slam.odometry_run.run_odometry``; the localization session steps a source frame by frame
(``OnlineOdometry``), with the same dataset wiring (``source_params``: GPS track, dataset VO).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from frontend.base import OdometryStep
from slam.datasets.base import Dataset, Frame
from slam.errors import ConfigError, DatasetError
from slam.pipeline.adapters import information_in_body, odometry_input, step_in_body
from slam.pipeline.stages import ProgressFn

log = logging.getLogger(__name__)



@dataclass
class OdometryChain:
    """Per-frame odometry of a traversal, in the body frame.

    rel: (N, 4, 4) T_{k-1}_{k} (rel[0] = identity); information: (N, 6, 6) ((rx..tz) order, zero
    where the step failed); ok: (N,) bool (ok[0] True); timestamps: (N,) s.
    """

    timestamps: np.ndarray
    rel: np.ndarray
    information: np.ndarray
    ok: np.ndarray

    def poses(self, T0: np.ndarray | None = None) -> np.ndarray:
        """(N, 4, 4) chained poses T_0_k (or T0 @ T_0_k)."""
        out = np.empty_like(self.rel)
        out[0] = np.eye(4) if T0 is None else T0
        for k in range(1, len(self.rel)):
            out[k] = out[k - 1] @ self.rel[k]
        return out

    def save(self, path: Path) -> None:
        from slam.fileio import atomic_path

        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, timestamps=self.timestamps, rel=self.rel, information=self.information, ok=self.ok)

    @staticmethod
    def load(path: Path) -> "OdometryChain":
        with np.load(path) as z:
            return OdometryChain(z["timestamps"], z["rel"], z["information"], z["ok"])


def run_chain(dataset: Dataset, source: str, params: dict, progress: ProgressFn | None = None,
              stage: str = "odometry", frames: int | None = None) -> OdometryChain:
    """Run the source over the first ``frames`` (default all) frames of ``dataset``."""
    from slam.odometry_run import run_odometry

    n = len(dataset) if frames is None else min(frames, len(dataset))
    cb = (lambda d, t: progress(stage, d, t)) if progress is not None else None
    res = run_odometry(dataset, source, params, None, indices=range(n), progress=cb, plots=False)
    steps = res.steps  # already in the body frame
    rel = np.stack([np.eye(4)] + [np.asarray(s.T_prev_curr, np.float64) for s in steps[1:]])
    info = np.stack([np.zeros((6, 6))] + [np.asarray(s.information, np.float64) if s.ok else np.zeros((6, 6)) for s in steps[1:]])
    ok = np.array([True] + [bool(s.ok) for s in steps[1:]])
    failed = int((~ok).sum())
    if failed:
        log.info("%s: %d of %d odometry steps failed", dataset.name, failed, n - 1)
    return OdometryChain(np.asarray(res.trajectory.timestamps, np.float64), rel, info, ok)


class OnlineOdometry:
    """One source stepped frame by frame; ``step`` returns the body-frame step.

    Offline sources (SfM) cannot run frame by frame: their steps are computed over the whole
    traversal first (``precomputed``) and handed out in order."""

    def __init__(self, dataset: Dataset, source: str, params: dict, frames: int) -> None:
        from frontend.registry import create_source
        from slam.odometry_run import source_params

        self.dataset = dataset
        self.rig = dataset.rig
        try:
            self.src = create_source(source, dataset.rig, **source_params(dataset, source, params))
        except (TypeError, ValueError, KeyError) as exc:
            raise ConfigError(f"odometry source {source!r} cannot run on {dataset.name or 'this dataset'}: {exc}") from None
        self.precomputed: OdometryChain | None = None
        if getattr(self.src, "offline", False):
            log.info("%s is an offline source: computing its steps over the whole traversal first", source)
            self.precomputed = run_chain(dataset, source, params, frames=frames)

    def step(self, frame: Frame) -> OdometryStep:
        if self.precomputed is not None:
            k = frame.index
            c = self.precomputed
            return OdometryStep(c.rel[k], c.information[k], bool(c.ok[k]))
        inp = odometry_input(frame)
        try:
            s = self.src.step(inp.timestamp, inp.images, inp.points)
        except ValueError as exc:  # the source cannot use this frame's data at all
            raise DatasetError(f"odometry on {self.dataset.name} frame {frame.index}: {exc}") from None
        return OdometryStep(step_in_body(s, self.rig), information_in_body(s, self.rig), s.ok, s.inliers, s.keyframe, s.message)
