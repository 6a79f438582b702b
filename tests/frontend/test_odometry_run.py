"""slam.odometry_run / `slam odometry` on the KITTI loader: outputs, metrics, black-frame recovery."""

from __future__ import annotations

import json

import numpy as np
import pytest

from frontend_data import KITTI, need
from slam.datasets.base import Dataset, Frame


def _kitti():
    need(KITTI)
    from slam.datasets.registry import open_sequence

    return open_sequence(f"kitti:{KITTI}")


class _WithBlackFrames(Dataset):
    """``base`` with ``n`` black frames inserted after frame ``at`` and no ground truth."""

    def __init__(self, base: Dataset, at: int, n: int, gt: bool) -> None:
        self.base, self.at, self.n = base, at, n
        self.name, self.condition, self.rig = base.name, base.condition, base.rig
        self.gt = base.gt if gt else None

    def __len__(self) -> int:
        return len(self.base) + self.n

    def _map(self, i: int) -> int | None:
        return i if i <= self.at else (None if i <= self.at + self.n else i - self.n)

    def __getitem__(self, i: int) -> Frame:
        j = self._map(i)
        if j is None:
            f = self.base[self.at]
            t = f.timestamp + 0.01 * (i - self.at)
            return Frame(i, t, {k: np.zeros_like(v) for k, v in f.images.items()})
        f = self.base[j]
        return Frame(i, f.timestamp, f.images, f.points, f.gps, f.gt_pose)

    @property
    def timestamps(self) -> np.ndarray:
        return np.array([self[i].timestamp for i in range(len(self))])


def test_run_odometry_writes_outputs(tmp_path):
    from slam.odometry_run import run_odometry
    from slam.trajectory_io import read_kitti, read_tum

    ds = _kitti()
    res = run_odometry(ds, "stereo", {}, tmp_path, indices=range(0, 30))
    assert res.frames == 30 and res.frames_ok == 30
    tum = read_tum(tmp_path / "trajectory.tum")
    assert np.allclose(tum.timestamps, ds.timestamps[:30])
    kit = read_kitti(tmp_path / "trajectory.kitti", tmp_path / "times.txt")
    assert np.allclose(kit.poses, tum.poses, atol=1e-6)
    m = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("ate_rmse_m", "rpe_trans_rmse_m", "rpe_rot_rmse_deg", "pairs", "frames", "frames_ok", "fps", "source", "align"):
        assert key in m
    assert m["source"] == "stereo" and m["align"] == "se3" and m["pairs"] == 30
    assert m["ate_rmse_m"] < 0.5
    assert (tmp_path / "plots" / "trajectory.png").stat().st_size > 1000
    assert "ok" in (tmp_path / "steps.csv").read_text().splitlines()[0]


def test_run_with_black_frames_and_no_ground_truth(tmp_path):
    from slam.odometry_run import run_odometry

    ds = _WithBlackFrames(_kitti(), at=10, n=5, gt=False)
    res = run_odometry(ds, "stereo", {}, tmp_path, indices=range(0, 25))
    ok = [s.ok for s in res.steps]
    assert all(ok[:11]) and not any(ok[11:17]) and all(ok[17:])
    assert res.metrics is None and not (tmp_path / "metrics.json").exists()
    assert (tmp_path / "trajectory.tum").exists()
    assert len(res.trajectory) == 25


def test_unknown_source_is_a_config_error():
    from slam.errors import ConfigError
    from slam.odometry_run import run_odometry

    with pytest.raises(ConfigError, match="unknown odometry source"):
        run_odometry(_kitti(), "nope", {}, None, indices=range(3))
    with pytest.raises(ConfigError, match="unknown parameters"):
        run_odometry(_kitti(), "stereo", {"max_cornerz": 3}, None, indices=range(3))
    with pytest.raises(ConfigError, match="ships no odometry"):
        run_odometry(_kitti(), "dataset", {}, None, indices=range(3))


def test_cli_odometry(tmp_path, capsys):
    from slam.cli import main

    need(KITTI)
    rc = main(["odometry", "--sequence", f"kitti:{KITTI}", "--source", "stereo", "--output", str(tmp_path),
               "--frames", "0:12", "-p", "max_corners=800", "--no-plots", "-q"])
    assert rc == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["frames"] == 12 and m["frames_ok"] == 12
    assert json.loads((tmp_path / "odometry.json").read_text())["params"] == {"max_corners": 800}
    assert main(["odometry", "--sequence", f"kitti:{KITTI}", "--source", "stereo", "-p", "oops", "-o", str(tmp_path)]) == 1


def test_dataset_source_from_a_trajectory_file(tmp_path):
    from slam.odometry_run import run_odometry
    from slam.trajectory_io import write_tum

    ds = _kitti()
    gt = ds.gt.subset(slice(0, 10))
    write_tum(tmp_path / "vo.tum", gt)
    res = run_odometry(ds, "dataset", {"path": str(tmp_path / "vo.tum"), "format": "tum"}, None, indices=range(10))
    assert res.frames_ok == 10
    assert res.metrics["ate_rmse_m"] < 1e-6  # the file is the ground truth itself


def test_mono_scale_from_gps_is_fed_the_dataset_gps_track():
    """`--source mono --param scale_from=gps` takes the GPS track from the dataset, like `gps` does."""
    from slam.datasets.registry import open_sequence
    from slam.errors import ConfigError
    from slam.odometry_run import source_params

    ds = open_sequence("synthetic-day")
    fixes = ds.gps_track()
    p = source_params(ds, "mono", {"scale_from": "gps"})
    np.testing.assert_array_equal(p["track_timestamps"], [f.timestamp for f in fixes])
    np.testing.assert_array_equal(p["track_positions"], np.stack([f.position for f in fixes]))
    assert "sigma" not in p  # a gps-source parameter: mono would reject it
    assert "track_timestamps" not in source_params(ds, "mono", {})
    with pytest.raises(ConfigError, match="scale_from=gps needs a GPS track"):
        source_params(_kitti(), "mono", {"scale_from": "gps"})
