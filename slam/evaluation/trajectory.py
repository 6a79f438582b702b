"""ATE and RPE on top of evo's library (evo.core.metrics), with se3 / sim3 / no alignment."""

from __future__ import annotations

import copy
import logging
from dataclasses import asdict, dataclass
from enum import Enum

import numpy as np

from slam.errors import TrajectoryError
from slam.geometry import Trajectory, associate

log = logging.getLogger(__name__)


class Alignment(str, Enum):
    se3 = "se3"  # rigid Umeyama alignment (stereo, RGB-D, LiDAR)
    sim3 = "sim3"  # with scale (monocular)
    none = "none"  # already in the ground-truth frame (e.g. a map-frame localization)


@dataclass
class TrajectoryMetrics:
    """Absolute and relative trajectory errors; the JSON keys are a public contract."""

    ate_rmse_m: float
    ate_mean_m: float
    ate_median_m: float
    ate_std_m: float
    ate_max_m: float
    rpe_trans_rmse_m: float
    rpe_rot_rmse_deg: float
    pairs: int
    align: str
    scale: float
    path_length_m: float

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class TrajectoryEvaluation:
    metrics: TrajectoryMetrics
    est_aligned: Trajectory  # the matched estimate poses after alignment
    gt_matched: Trajectory  # the matched ground-truth poses
    ate_errors: np.ndarray  # (pairs,) translation error per matched pose, metres


def _orthonormalize(poses: np.ndarray) -> np.ndarray:
    """Project rotations onto SO(3) (SVD). Real ground truth (7-Scenes) stores slightly
    non-orthonormal matrices, which evo's Lie-algebra checks reject."""
    U, _, Vt = np.linalg.svd(poses[:, :3, :3])
    R = U @ Vt
    flip = np.linalg.det(R) < 0
    U[flip, :, -1] *= -1
    out = poses.copy()
    out[:, :3, :3] = U @ Vt
    return out


def _to_evo(traj: Trajectory):
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(poses_se3=list(_orthonormalize(traj.poses)), timestamps=traj.timestamps.copy())


def match(est: Trajectory, gt: Trajectory, max_diff: float = 0.01, by_index: bool = False) -> tuple[Trajectory, Trajectory]:
    """Pair estimate and ground-truth poses by timestamp (or by index, as for KITTI files)."""
    if len(est) == 0 or len(gt) == 0:
        raise TrajectoryError(f"cannot evaluate: the {'estimate' if len(est) == 0 else 'ground truth'} is empty")
    if by_index:
        if len(est) != len(gt):
            raise TrajectoryError(
                f"matching by index needs equal lengths: estimate has {len(est)} poses, ground truth {len(gt)}"
            )
        return est, gt
    assoc = associate(est.timestamps, gt.timestamps, max_diff=max_diff)
    if len(assoc) < 3:
        raise TrajectoryError(
            f"only {len(assoc)} estimate poses have a ground-truth timestamp within {max_diff} s "
            f"(estimate {est.timestamps[0]:.3f}..{est.timestamps[-1]:.3f} s, "
            f"ground truth {gt.timestamps[0]:.3f}..{gt.timestamps[-1]:.3f} s); "
            "are both on the same clock and in seconds?"
        )
    return est.subset(assoc.a), gt.subset(assoc.b)


def evaluate_trajectory(
    est: Trajectory,
    gt: Trajectory,
    align: Alignment | str = Alignment.se3,
    max_diff: float = 0.01,
    by_index: bool = False,
    rpe_delta: int = 1,
) -> TrajectoryEvaluation:
    """ATE (translation part, after alignment) and RPE over ``rpe_delta`` frames.

    The alignment is evo's Umeyama over all matched poses, as ``evo_ape -a`` / ``-as`` does.
    """
    from evo.core import metrics

    align = Alignment(align)
    est_m, gt_m = match(est, gt, max_diff, by_index)
    ref = _to_evo(gt_m)
    e = _to_evo(est_m)
    scale = 1.0
    if align is not Alignment.none:
        if len(est_m) < 3:
            raise TrajectoryError("alignment needs at least 3 matched poses")
        try:
            _, _, scale = e.align(ref, correct_scale=align is Alignment.sim3)
        except Exception as exc:  # evo raises its own GeometryException for degenerate input
            raise TrajectoryError(f"alignment failed ({exc}); is the trajectory degenerate (all poses equal)?") from exc

    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, e))
    s = ape.get_all_statistics()

    rpe_t = rpe_r = float("nan")
    if len(est_m) > rpe_delta:
        # RPE is alignment-invariant for se3; with sim3 the aligned (scaled) copy is the fair input.
        rt = metrics.RPE(metrics.PoseRelation.translation_part, delta=rpe_delta, delta_unit=metrics.Unit.frames)
        rt.process_data((ref, e))
        rr = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=rpe_delta, delta_unit=metrics.Unit.frames)
        rr.process_data((ref, e))
        rpe_t = float(rt.get_statistic(metrics.StatisticsType.rmse))
        rpe_r = float(rr.get_statistic(metrics.StatisticsType.rmse))

    aligned = Trajectory(est_m.timestamps.copy(), np.stack(e.poses_se3))
    m = TrajectoryMetrics(
        ate_rmse_m=float(s["rmse"]),
        ate_mean_m=float(s["mean"]),
        ate_median_m=float(s["median"]),
        ate_std_m=float(s["std"]),
        ate_max_m=float(s["max"]),
        rpe_trans_rmse_m=rpe_t,
        rpe_rot_rmse_deg=rpe_r,
        pairs=len(est_m),
        align=align.value,
        scale=float(scale),
        path_length_m=gt_m.path_length(),
    )
    return TrajectoryEvaluation(m, aligned, copy.deepcopy(gt_m), np.asarray(ape.error, dtype=np.float64))
