"""The CLI: library errors become one line and exit code 1, never a traceback."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from slam.geometry import Trajectory, from_rotvec
from slam.trajectory_io import write_tum

REPO = Path(__file__).resolve().parents[1]


def slam_cli(*args: str, cwd: Path | None = None, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "slam", *args], capture_output=True, text=True,
                          cwd=cwd or REPO, timeout=timeout)


def _traj(tmp_path: Path, name: str, shift: float = 0.0) -> Path:
    poses = np.stack([from_rotvec([0, 0, 0.01 * k], [k, np.sin(k / 5), 0]) for k in range(60)])
    tr = Trajectory(np.arange(60) * 0.1 + shift, poses)
    return write_tum(tmp_path / name, tr)


def test_help_lists_the_commands():
    r = slam_cli("--help")
    assert r.returncode == 0
    for cmd in ("eval-traj", "datasets"):
        assert cmd in r.stdout


def test_eval_traj_writes_json_and_plots(tmp_path):
    est, gt = _traj(tmp_path, "est.tum"), _traj(tmp_path, "gt.tum")
    r = slam_cli("eval-traj", str(est), str(gt), "--format", "tum", "--align", "se3",
                 "--json", str(tmp_path / "m.json"), "--plot", str(tmp_path / "plots"))
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "m.json").read_text())
    for key in ("ate_rmse_m", "ate_mean_m", "ate_max_m", "rpe_trans_rmse_m", "rpe_rot_rmse_deg", "pairs", "align"):
        assert key in m
    assert m["ate_rmse_m"] < 1e-9 and m["pairs"] == 60 and m["align"] == "se3"
    assert (tmp_path / "plots" / "trajectory.png").stat().st_size > 1000
    assert (tmp_path / "plots" / "ate_over_time.png").stat().st_size > 1000


def _assert_one_line_error(r: subprocess.CompletedProcess, *needles: str) -> None:
    assert r.returncode == 1, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_malformed_file_is_one_clear_line(tmp_path):
    bad = tmp_path / "bad.tum"
    bad.write_text("0 0 0 0 0 0 0 1\n0.1 0 0 zero 0 0 0 1\n")
    gt = _traj(tmp_path, "gt.tum")
    _assert_one_line_error(slam_cli("eval-traj", str(bad), str(gt)), "bad.tum:2", "expected")


def test_empty_file_is_one_clear_line(tmp_path):
    empty = tmp_path / "empty.tum"
    empty.write_text("")
    _assert_one_line_error(slam_cli("eval-traj", str(empty), str(_traj(tmp_path, "gt.tum"))), "empty.tum")


def test_mismatched_timestamps_is_one_clear_line(tmp_path):
    est, gt = _traj(tmp_path, "est.tum", shift=1000.0), _traj(tmp_path, "gt.tum")
    _assert_one_line_error(slam_cli("eval-traj", str(est), str(gt)), "same clock")


def test_bad_option_value_is_one_clear_line(tmp_path):
    t = _traj(tmp_path, "gt.tum")
    _assert_one_line_error(slam_cli("eval-traj", str(t), str(t), "--align", "affine"), "sim3")


def test_missing_file_is_one_clear_line(tmp_path):
    t = _traj(tmp_path, "gt.tum")
    _assert_one_line_error(slam_cli("eval-traj", str(tmp_path / "nope.tum"), str(t)), "nope.tum")


def test_unknown_sequence_is_one_clear_line():
    from slam.datasets.registry import open_sequence
    from slam.errors import UnknownSequenceError

    with pytest.raises(UnknownSequenceError, match="LOADER:PATH"):
        open_sequence("no-such-sequence")


def test_eval_traj_kitti_sim3_on_real_files(tmp_path):
    d = shared_path("trajectories")
    r = slam_cli("eval-traj", str(d / "KITTI_00_ORB.txt"), str(d / "KITTI_00_gt.txt"), "--format", "kitti",
                 "--align", "sim3", "--json", str(tmp_path / "m.json"), "--quiet")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["pairs"] == 4541 and m["align"] == "sim3"
    assert 0.5 < m["ate_rmse_m"] < 2.0
    # The command reports exactly what the library computes, which tests/test_evaluation_trajectory.py
    # checks against evo_ape to 1e-6 m: so `slam eval-traj` agrees with `evo_ape kitti ... -as`.
    from slam.evaluation.trajectory import evaluate_trajectory
    from slam.trajectory_io import read_kitti

    lib = evaluate_trajectory(read_kitti(d / "KITTI_00_ORB.txt"), read_kitti(d / "KITTI_00_gt.txt"), "sim3",
                              by_index=True).metrics
    assert abs(m["ate_rmse_m"] - lib.ate_rmse_m) < 1e-9
    assert abs(m["rpe_trans_rmse_m"] - lib.rpe_trans_rmse_m) < 1e-9


@pytest.mark.parametrize("args, needle", [
    (("eval-traj",), "Missing argument"),
    (("no-such-command",), "No such command"),
    (("datasets", "--no-such-option"), "No such option"),
])
def test_usage_errors_are_one_line_without_traceback(args, needle):
    """typer vendors click: its usage errors must not escape main() as a traceback."""
    from slam.cli import main

    r = slam_cli(*args)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert needle in lines[0] and "--help" in lines[0]
    assert main(list(args)) == 2  # the in-process entry point returns the code instead of raising


def test_bad_source_and_missing_dataset_are_one_clear_line(tmp_path):
    _assert_one_line_error(slam_cli("odometry", "--sequence", "synthetic-day", "--source", "nope", "-q",
                                    "--output", str(tmp_path / "o")), "unknown odometry source 'nope'", "stereo")
    _assert_one_line_error(slam_cli("odometry", "--sequence", f"kitti:{tmp_path / 'nope'}", "--source", "stereo"),
                           "nope", "calib.txt", "cvlibs")


def test_a_bad_method_or_source_of_a_session_is_one_line_before_any_map_folder(tmp_path):
    """`slam run --place-recognition bogus` was a KeyError traceback at the training stage, after a
    frame pass into a map folder named after it."""
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"output: {{root: {tmp_path / 'results'}}}\n")
    _assert_one_line_error(slam_cli("run", "--config", str(cfg), "--place-recognition", "bogus"),
                           "place_recognition.method 'bogus'", "deepseqslam")
    _assert_one_line_error(slam_cli("run", "--config", str(cfg), "--odometry", "bogus"),
                           "odometry.source 'bogus'", "stereo")
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize("body,needle", [
    # a string for a number whose default is None was a TypeError in the backend
    ("backend: {level_sigma_deg: abc}", "level_sigma_deg: expected a number"),
    ("session: {loop_threads: 0}", "session.loop_threads"),  # a RuntimeError after the map was built
    ("session: {prefetch_frames: -3}", "session.prefetch_frames"),
    # taken as is before (or, for width 0, rendered at the default size)
    ("backend: {gps_sigma_m: -3}", "backend.gps_sigma_m"),
    ("training: {lr: -1}", "training.lr"),
    ("session: {dataset_options: {width: 0}}", "too small"),
])
def test_a_bad_number_or_type_in_a_session_config_is_one_line_before_any_work(tmp_path, body, needle):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"output: {{root: {tmp_path / 'results'}}}\n{body}\n")
    _assert_one_line_error(slam_cli("run", "--config", str(cfg)), needle)
    assert not (tmp_path / "results").exists()


def test_eval_traj_rejects_a_negative_max_diff_and_times_for_a_clocked_format(tmp_path):
    t = tmp_path / "t.tum"
    t.write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n2 2 0 0 0 0 0 1\n")
    _assert_one_line_error(slam_cli("eval-traj", str(t), str(t), "--max-diff", "-1"), "--max-diff")
    _assert_one_line_error(slam_cli("eval-traj", str(t), str(t), "--est-times", str(t)), "--est-times is for KITTI")
