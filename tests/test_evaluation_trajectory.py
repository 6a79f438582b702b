"""ATE/RPE: agreement with evo's own CLI, and known answers."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from slam.errors import TrajectoryError
from slam.evaluation.trajectory import evaluate_trajectory
from slam.geometry import Trajectory, from_rotvec
from slam.trajectory_io import read_kitti, read_tum


def _evo_ape_rmse(tmp_path: Path, args: list[str]) -> float:
    exe = shutil.which("evo_ape") or str(Path(sys.executable).parent / "evo_ape")
    out = tmp_path / "res.zip"
    subprocess.run([exe, *args, "--save_results", str(out), "--no_warnings"], check=True,
                   capture_output=True, timeout=300)
    from evo.tools import file_interface

    return float(file_interface.load_res_file(str(out)).stats["rmse"])


def test_kitti_sim3_agrees_with_evo_ape(tmp_path):
    d = shared_path("trajectories")
    est, gt = d / "KITTI_00_ORB.txt", d / "KITTI_00_gt.txt"
    ours = evaluate_trajectory(read_kitti(est), read_kitti(gt), "sim3", by_index=True).metrics
    ref = _evo_ape_rmse(tmp_path, ["kitti", str(gt), str(est), "-as"])
    assert abs(ours.ate_rmse_m - ref) < 1e-6
    assert ours.pairs == 4541


def test_tum_se3_with_association_agrees_with_evo_ape(tmp_path):
    d = shared_path("trajectories")
    est, gt = d / "fr2_desk_ORB.txt", d / "fr2_desk_groundtruth.txt"
    ours = evaluate_trajectory(read_tum(est), read_tum(gt), "se3").metrics
    ref = _evo_ape_rmse(tmp_path, ["tum", str(gt), str(est), "-a"])
    assert abs(ours.ate_rmse_m - ref) < 1e-6


def _gt(n=200, seed=0) -> Trajectory:
    rng = np.random.default_rng(seed)
    poses, T = [], np.eye(4)
    for _ in range(n):
        T = T @ from_rotvec(rng.normal(size=3) * 0.05, [1.0, 0.1 * rng.normal(), 0.05 * rng.normal()])
        poses.append(T)
    return Trajectory(np.arange(n) * 0.1, np.stack(poses))


def test_rigidly_moved_copy_has_zero_ate_after_se3():
    gt = _gt()
    M = from_rotvec([0.3, -0.2, 1.0], [10, -5, 3])
    est = gt.transformed(M)
    m = evaluate_trajectory(est, gt, "se3").metrics
    assert m.ate_rmse_m < 1e-9
    assert m.rpe_trans_rmse_m < 1e-9
    # without alignment the offset shows
    assert evaluate_trajectory(est, gt, "none").metrics.ate_rmse_m > 1.0


def test_scaled_copy_needs_sim3():
    gt = _gt()
    est = Trajectory(gt.timestamps, gt.poses.copy())
    est.poses[:, :3, 3] *= 0.37
    est = est.transformed(from_rotvec([0, 0, 0.5], [1, 2, 3]))
    assert evaluate_trajectory(est, gt, "se3").metrics.ate_rmse_m > 1.0
    m = evaluate_trajectory(est, gt, "sim3").metrics
    assert m.ate_rmse_m < 1e-8
    assert m.scale == pytest.approx(1 / 0.37, rel=1e-9)


def test_known_noise_gives_expected_rmse():
    gt = _gt(n=5000, seed=3)
    sigma = 0.2
    noise = np.random.default_rng(7).normal(scale=sigma, size=(len(gt), 3))
    est = Trajectory(gt.timestamps, gt.poses.copy())
    est.poses[:, :3, 3] += noise
    m = evaluate_trajectory(est, gt, "none").metrics
    # 3-D isotropic noise: RMSE of the error norm = sigma * sqrt(3)
    assert m.ate_rmse_m == pytest.approx(sigma * np.sqrt(3), rel=0.02)


def test_no_common_timestamps_is_a_clear_error():
    gt = _gt(50)
    est = Trajectory(gt.timestamps + 100.0, gt.poses)
    with pytest.raises(TrajectoryError, match="same clock"):
        evaluate_trajectory(est, gt)
    with pytest.raises(TrajectoryError, match="equal lengths"):
        evaluate_trajectory(gt.subset(slice(0, 10)), gt, by_index=True)
