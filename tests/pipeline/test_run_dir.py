"""A session rerun into the same --output folder: the earlier run's outputs go, nothing else."""

from __future__ import annotations

from slam.pipeline.outputs import make_run_dir


def test_an_earlier_run_in_the_output_folder_is_replaced_not_mixed(tmp_path):
    out = tmp_path / "run"
    (out / "plots").mkdir(parents=True)
    for name in ("metrics.json", "trajectory.tum", "trajectory.kitti", "plots/pr_curve.png"):
        (out / name).write_text("old")
    (out / "notes.txt").write_text("mine")
    assert make_run_dir(tmp_path / "root", "synthetic-night", out) == out
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == ["notes.txt"]
    # a folder without a run in it (no metrics.json) is left as it is
    other = tmp_path / "other"
    other.mkdir()
    (other / "trajectory.tum").write_text("someone's")
    make_run_dir(tmp_path / "root", "synthetic-night", other)
    assert (other / "trajectory.tum").read_text() == "someone's"
