"""A saved map across processes and damage: `slam map` then `slam run` in separate processes reuse
the map and equal one `slam run`; a corrupt model or map file is one line and exit 1; a corrupt
descriptor cache is recomputed."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from slam.cli import main

FRAMES = 60  # at 128 x 96 the session relocalizes after ~40 frames
OPTS = f"session: {{dataset_options: {{frames: {FRAMES}, width: 128, height: 96}}}}\n"
SAME_KEYS = ("ate_rmse_m", "reloc_recall", "reloc_precision", "pr_auc", "frames", "relocalizations")


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "slam.cli", *args], capture_output=True, text=True, env=env, timeout=600)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("saved")
    cfg = root / "cfg.yaml"
    cfg.write_text(f"output: {{root: {root / 'results'}}}\n" + OPTS)
    # one process maps, another localizes
    r = _cli("map", "--sequence", "synthetic-day", "--config", str(cfg), "--quiet")
    assert r.returncode == 0, r.stderr
    r = _cli("run", "--config", str(cfg), "--output", str(root / "run2"), "--quiet")
    assert r.returncode == 0, r.stderr
    # one `slam run` from nothing, in this process
    cfg1 = root / "cfg1.yaml"
    cfg1.write_text(f"output: {{root: {root / 'results1'}}}\n" + OPTS)
    assert main(["run", "--config", str(cfg1), "--output", str(root / "run1"), "--quiet"]) == 0
    maps = list((root / "results" / "maps" / "synthetic-day").iterdir())
    assert len(maps) == 1
    return root, cfg, maps[0]


@pytest.mark.timeout(900)
def test_map_then_run_in_separate_processes_reuses_the_map(built):
    root, _, _ = built
    two = json.loads((root / "run2" / "metrics.json").read_text())
    one = json.loads((root / "run1" / "metrics.json").read_text())
    assert two["map_stages_run"] == []  # `slam run` found every stage of `slam map` done
    assert one["map_stages_run"][:2] == ["frames", "loops"]
    for k in SAME_KEYS:
        assert two[k] == pytest.approx(one[k], abs=1e-9, nan_ok=True), k
    assert two["relocalizations"] >= 1
    for name in ("trajectory.tum", "frames.csv"):
        assert (root / "run2" / name).read_text() == (root / "run1" / name).read_text(), name
    # the same matches and decisions; scores agree to float noise (BLAS threads differ per process)
    rows = [list(csv.DictReader(open(root / r / "place_matches.csv"))) for r in ("run1", "run2")]
    assert len(rows[0]) == len(rows[1])
    for a, b in zip(*rows):
        assert (a["ref_idx"], a["accepted"], a["verified"]) == (b["ref_idx"], b["accepted"], b["verified"])
        assert float(a["score"]) == pytest.approx(float(b["score"]), abs=1e-4)


def _damaged_copy(tmp_path: Path, map_dir: Path) -> Path:
    copy = tmp_path / "maps" / map_dir.parent.name / map_dir.name
    shutil.copytree(map_dir, copy)
    return copy


@pytest.mark.timeout(600)
@pytest.mark.parametrize("target,damage", [
    ("model/deepseqslam.pt", "truncate"),
    ("model/deepseqslam.pt", "flip"),
    ("map/map.npz", "flip"),
    ("map/map.npz", "truncate"),
])
def test_a_damaged_map_file_is_one_line_and_exit_1(built, tmp_path, capsys, target, damage):
    root, _, map_dir = built
    copy = _damaged_copy(tmp_path, map_dir)
    f = copy / target
    data = bytearray(f.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    else:
        mid = len(data) // 2
        data[mid:mid + 64] = bytes(255 - b for b in data[mid:mid + 64])
    f.write_bytes(bytes(data))
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"output: {{root: {tmp_path}}}\n" + OPTS)
    capsys.readouterr()
    rc = main(["run", "--config", str(cfg), "--output", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 1
    assert len(err.splitlines()) == 1, err
    assert err.startswith("slam: error:") and Path(target).name in err, err
    assert "Traceback" not in err


@pytest.mark.timeout(600)
def test_an_unreadable_map_record_is_saved_again(built, tmp_path):
    """session_map.json is the save stage's product: a garbage one is rewritten, not trusted."""
    root, _, map_dir = built
    copy = _damaged_copy(tmp_path, map_dir)
    (copy / "session_map.json").write_text("{not json")
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"output: {{root: {tmp_path}}}\n" + OPTS)
    assert main(["run", "--config", str(cfg), "--output", str(tmp_path / "run"), "--quiet"]) == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["map_stages_run"] == ["save"]
    assert json.loads((copy / "session_map.json").read_text())["reference"] == "synthetic-day"


def test_a_corrupt_descriptor_cache_is_recomputed(tmp_path, caplog):
    from loop_closure.descriptors import create_descriptor
    from loop_closure.descriptors.cache import cache_dir_for, compute_descriptors

    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (48, 64), dtype=np.uint8) for _ in range(12)]
    desc = create_descriptor("patchnorm", width=16, height=12, patch=4)
    first = compute_descriptors(desc, lambda i: images[i], len(images), tmp_path, "seq")
    final = cache_dir_for(tmp_path, "seq", len(images), desc) / "descriptors.npy"
    final.write_bytes(final.read_bytes()[:100])  # truncated
    again = compute_descriptors(desc, lambda i: images[i], len(images), tmp_path, "seq")
    np.testing.assert_array_equal(first, again)
    assert "unreadable" in caplog.text and str(final) in caplog.text
    assert np.load(final).shape == first.shape  # rewritten whole


def test_the_recipe_is_recorded(built):
    """metrics.json of slam run records the place-recognition recipe as it ran (the preset's
    DeepSeqSLAM here: the library's slots recipe at 2048 units, its projection hidden // ds dims a
    frame, imprinted with 0 epochs, 128x96 patchnorm)."""
    root, _, _ = built
    r = json.loads((root / "run1" / "metrics.json").read_text())["recipe"]
    st = r["recognizer"]["settings"]
    assert r["descriptor"] == "patchnorm" and r["descriptor_dim"] == 128 * 96
    assert r["recognizer"]["class"] == "DeepSeqSLAM" and st["hidden"] == 2048
    assert st["whiten"] == 2048 // st["ds"] and st["integrator_layout"] == "slots"
    assert st["epochs"] == 0 and r["positions"] == "none"


def test_stage_seconds_break_the_run_down(built):
    root, _, _ = built
    m = json.loads((root / "run1" / "metrics.json").read_text())
    t = m["stage_seconds"]
    assert set(t["map"]) == {"frames", "scale", "loops", "graph", "training", "save"}
    loop = t["localize"]
    for part in ("dataset read / render", "odometry", "descriptor", "waiting for the localizer"):
        assert loop[part]["calls"] >= FRAMES - 1, part
        assert loop[part]["seconds"] > 0
    # the recognizer (no position input), the reads and the localizer run in threads beside the
    # loop (the localizer's parts under its name)
    beside = t["localize, beside the loop"]
    for part in ("dataset read / render", "recognizer", "localizer", "localizer: backend"):
        assert beside[part]["calls"] == FRAMES and beside[part]["seconds"] > 0, part
    assert beside["localizer: recognizer (waiting, run beside the odometry)"]["calls"] == FRAMES
    assert beside["localizer"]["seconds"] >= beside["localizer: backend"]["seconds"]
    parts = sum(v["seconds"] for v in loop.values())
    assert parts == pytest.approx(t["session"]["localize"], abs=0.05)  # "gating and bookkeeping" is the rest
    assert loop["gating and bookkeeping"]["seconds"] >= -0.01
    assert t["session"]["write outputs"] > 0
    assert sum(t["session"].values()) <= m["total_seconds"] + 0.01
    assert "Time per stage" in (root / "run1" / "report.html").read_text()


class _GarbageTruth:
    """A query traversal whose ground truth (per frame and as a trajectory) is random."""

    def __init__(self, ds, seed: int = 7):
        from dataclasses import replace

        from slam.geometry import Trajectory, from_rotvec

        rng = np.random.default_rng(seed)
        self._ds, self._replace = ds, replace
        self._poses = np.stack([from_rotvec(rng.normal(0, 2, 3), rng.normal(0, 500, 3)) for _ in range(len(ds))])
        self.gt = Trajectory(np.asarray(ds.timestamps, np.float64), self._poses)

    def __len__(self):
        return len(self._ds)

    def __getitem__(self, k):
        return self._replace(self._ds[k], gt_pose=self._poses[k].copy())

    def __getattr__(self, name):
        return getattr(self._ds, name)


@pytest.mark.timeout(600)
def test_the_query_ground_truth_never_changes_the_estimate(built, monkeypatch, tmp_path):
    """The same session with the query's ground truth replaced by garbage: the same trajectory,
    the same matches and states (ground truth is read by the evaluation only)."""
    import slam.pipeline.run as run_mod

    root, cfg, _ = built
    real_open = run_mod.open_dataset
    monkeypatch.setattr(run_mod, "open_dataset", lambda spec, data_root, c: _GarbageTruth(real_open(spec, data_root, c)))
    assert main(["run", "--config", str(cfg), "--output", str(tmp_path / "garbage"), "--quiet"]) == 0
    g = json.loads((tmp_path / "garbage" / "metrics.json").read_text())
    assert g["map_stages_run"] == []
    assert (tmp_path / "garbage" / "trajectory.tum").read_text() == (root / "run2" / "trajectory.tum").read_text()
    states = [[r["state"], r["claimed"]] for r in csv.DictReader(open(tmp_path / "garbage" / "frames.csv"))]
    states2 = [[r["state"], r["claimed"]] for r in csv.DictReader(open(root / "run2" / "frames.csv"))]
    assert states == states2
    ra = [(r["ref_idx"], r["accepted"]) for r in csv.DictReader(open(tmp_path / "garbage" / "place_matches.csv"))]
    rb = [(r["ref_idx"], r["accepted"]) for r in csv.DictReader(open(root / "run2" / "place_matches.csv"))]
    assert ra == rb
    assert g["ate_rmse_m"] > 100  # the evaluation did see the garbage


@pytest.mark.timeout(900)
def test_run_ground_truth_file_gives_the_place_metrics_of_the_poses(built, tmp_path, capsys):
    """`slam run --ground-truth` with the truth the poses imply (frames within the place
    tolerance) reproduces the place metrics of the pose-based evaluation; the trajectory is untouched."""
    from slam.pipeline.adapters import per_frame_gt
    from slam.pipeline.mapping import open_dataset
    from slam.pipeline.settings import load_session_config

    root, cfg, _ = built
    two = json.loads((root / "run2" / "metrics.json").read_text())
    tol = two["session_scale"]["derived"]["session.evaluation.place_tolerance_m"]
    c = load_session_config(cfg)
    q = per_frame_gt(open_dataset("synthetic-night", None, c), FRAMES)[:, :3, 3]
    r = per_frame_gt(open_dataset("synthetic-day", None, c), FRAMES)[:, :3, 3]
    truth = np.linalg.norm(q[:, None] - r[None], axis=2) <= tol
    path = tmp_path / "truth.csv"
    path.write_text("query,reference\n" + "".join(f"{i},{j}\n" for i, j in zip(*np.nonzero(truth))))
    out = tmp_path / "run_gt"
    assert main(["run", "--config", str(cfg), "--output", str(out), "--quiet", "--ground-truth", str(path)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["ground_truth"].startswith(str(path)) and "ground-truth file" in m["place_tolerance"]
    for k in ("place_recall_at_1", "pr_auc", "accepted_matches_precision", "reloc_recall", "ate_rmse_m"):
        assert m[k] == pytest.approx(two[k], abs=1e-12), k
    assert (out / "trajectory.tum").read_text() == (root / "run2" / "trajectory.tum").read_text()
    # a truth file made for other sizes: one line naming the file, exit 1
    bad = tmp_path / "short.npz"
    np.savez(bad, GThard=truth[:-1].T)
    capsys.readouterr()
    assert main(["run", "--config", str(cfg), "--output", str(tmp_path / "bad"), "--quiet", "--ground-truth", str(bad)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "short.npz" in err[0]


@pytest.mark.timeout(600)
def test_the_threads_beside_the_loop_change_no_decision(built, tmp_path):
    """The session in one thread (no prefetch, recognizer and localizer in the loop's thread)
    gives the threaded run's trajectory, frame states and place decisions byte for byte: each
    thread takes the frames in order, so the overlap changes only when the work is done."""
    root, cfg, _ = built
    plain = tmp_path / "plain.yaml"
    plain.write_text(cfg.read_text().replace("session: {", "session: {prefetch_frames: 0, parallel_recognizer: false, "
                                                            "parallel_localizer: false, "))
    assert main(["run", "--config", str(plain), "--output", str(tmp_path / "plain"), "--quiet"]) == 0
    m = json.loads((tmp_path / "plain" / "metrics.json").read_text())
    assert "localizer" not in m["stage_seconds"]["localize, beside the loop"]
    assert m["stage_seconds"]["localize"]["verification"]["calls"] > 0  # in the loop's own clock
    for name in ("trajectory.tum", "frames.csv", "place_matches.csv"):
        assert (tmp_path / "plain" / name).read_text() == (root / "run2" / name).read_text(), name


@pytest.mark.timeout(600)
def test_a_session_that_cannot_go_on_keeps_the_frames_before(built, tmp_path, monkeypatch, capsys):
    """An ill-posed pose graph at frame 45: the 45 frames before are evaluated and written,
    metrics.json says where it stopped, and the CLI exits 1 with one line naming the folder."""
    from backend.errors import BackendError
    from slam.pipeline.localization import Localizer

    root, cfg, _ = built
    real = Localizer.step

    def step(self, k, *a, **kw):
        if k == 45:
            raise BackendError("iSAM2 update failed: Indeterminate linear system (injected)")
        return real(self, k, *a, **kw)

    monkeypatch.setattr(Localizer, "step", step)
    out = tmp_path / "stopped"
    capsys.readouterr()
    assert main(["run", "--config", str(cfg), "--output", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stopped at frame 45" in err[0] and str(out) in err[0]
    m = json.loads((out / "metrics.json").read_text())
    assert m["stopped"]["frame"] == 45 and "Indeterminate" in m["stopped"]["error"] and m["frames"] == 45
    rows = list(csv.DictReader(open(out / "frames.csv")))
    assert len(rows) == 45 and (out / "trajectory_odometry_only.tum").exists()
    one = json.loads((root / "run1" / "metrics.json").read_text())
    assert m["relocalizations"] == one["relocalizations"]  # the frames before are the full run's


@pytest.mark.timeout(600)
def test_a_stop_is_not_hidden_by_an_error_in_the_frames_read_ahead(built, tmp_path, monkeypatch, capsys):
    """Pipelined, the odometry of frame 46 runs before frame 45's localization is collected: an
    error there (never reached by a one-thread loop) must not hide the stop at frame 45."""
    from backend.errors import BackendError
    from slam.errors import DatasetError
    from slam.pipeline.localization import Localizer
    from slam.pipeline.odometry import OnlineOdometry

    root, cfg, _ = built
    real_step, real_odo = Localizer.step, OnlineOdometry.step

    def step(self, k, *a, **kw):
        if k == 45:
            raise BackendError("iSAM2 update failed: Indeterminate linear system (injected)")
        return real_step(self, k, *a, **kw)

    def odo(self, frame):
        if frame.index == 46:
            raise DatasetError("frame 46 unreadable (injected)")
        return real_odo(self, frame)

    monkeypatch.setattr(Localizer, "step", step)
    monkeypatch.setattr(OnlineOdometry, "step", odo)
    out = tmp_path / "stopped"
    assert main(["run", "--config", str(cfg), "--output", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "stopped at frame 45" in err and "unreadable" not in err
    assert json.loads((out / "metrics.json").read_text())["frames"] == 45


@pytest.mark.timeout(900)
def test_a_mono_query_localizes_in_the_stereo_survey_map_without_rebuilding_it(built):
    """`slam run --odometry mono --map-odometry stereo`: the stereo map as it is (no stage runs, no
    second map folder); the query's steps are the mono source's; the reference frames verify with
    the survey's depth: the features kept for the stereo sessions ("sensor depth") are the ones
    read, where a monocular map would add its own "map structure" file."""
    root, _, map_dir = built
    kept = sorted(p.name for p in map_dir.glob("verification_features-*.npz"))
    assert kept  # the stereo sessions verified against this map
    cfg = root / "cfg-mono.yaml"  # the same map (loader options), a shorter query
    cfg.write_text(f"output: {{root: {root / 'results'}}}\n"
                   f"session: {{dataset_options: {{frames: {FRAMES}, width: 128, height: 96}}, max_frames: 30}}\n")
    out = root / "mono-in-stereo"
    assert main(["run", "--config", str(cfg), "--odometry", "mono", "--map-odometry", "stereo",
                 "--output", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["map_stages_run"] == [] and Path(m["map_dir"]) == map_dir.resolve()
    assert (m["odometry"], m["map_odometry"]) == ("mono", "stereo")
    assert len(list((root / "results" / "maps" / "synthetic-day").iterdir())) == 1
    assert sorted(p.name for p in map_dir.glob("verification_features-*.npz")) == kept


@pytest.mark.timeout(600)
@pytest.mark.parametrize("targets,stage", [
    (("odometry.npz",), "frames"),  # a BadZipFile traceback before
    (("loops.json",), "loops"),  # a JSONDecodeError naming no file before
])
def test_a_truncated_stage_product_is_rebuilt(built, tmp_path, targets, stage):
    root, _, map_dir = built
    copy = _damaged_copy(tmp_path, map_dir)
    for pattern in targets:
        files = list(copy.glob(pattern))
        assert files, pattern
        for f in files:
            f.write_bytes(f.read_bytes()[: max(1, f.stat().st_size // 3)])
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"output: {{root: {tmp_path}}}\n" + OPTS)
    assert main(["run", "--config", str(cfg), "--output", str(tmp_path / "run"), "--quiet"]) == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    one = json.loads((root / "run1" / "metrics.json").read_text())
    assert stage in m["map_stages_run"]
    assert m["reloc_recall"] == pytest.approx(one["reloc_recall"], abs=1e-9)


def test_a_truncated_chunk_of_an_interrupted_pass_is_recomputed(tmp_path, caplog):
    """The chunks an interrupted frame pass keeps: a truncated one (a BadZipFile traceback before)
    is computed again, to the same numbers."""
    from slam.datasets import open_sequence
    from slam.pipeline.framepass import CHUNK, run_frame_pass
    from slam.pipeline.recognition import make_descriptor

    ds = open_sequence("synthetic-day", width=128, height=96, frames=CHUNK + 8, lidar=False)
    desc = make_descriptor("patchnorm")
    first = run_frame_pass(ds, "stereo", {}, desc, tmp_path / "chunks", prefetch=0)
    chunk = tmp_path / "chunks" / "chunk_00000000.npz"
    chunk.write_bytes(chunk.read_bytes()[:200])
    again = run_frame_pass(ds, "stereo", {}, desc, tmp_path / "chunks", prefetch=0)
    assert "unreadable" in caplog.text and str(chunk) in caplog.text
    np.testing.assert_array_equal(first.descriptors, again.descriptors)
    np.testing.assert_allclose(first.chain.rel[: CHUNK], again.chain.rel[: CHUNK], atol=1e-9)


@pytest.mark.timeout(600)
def test_ctrl_c_while_localizing_writes_the_frames_so_far_and_exits_130(built, tmp_path, monkeypatch):
    """Ctrl-C in the loop kept nothing before (exit 130, no output folder). Now the frames already
    submitted finish, the session is evaluated and written with metrics.json "stopped", exit 130."""
    from slam.pipeline import localization

    root, cfg, _ = built
    real = localization.SessionLoop.submit

    def submit(self, frame):
        if self._submitted == 25:
            raise KeyboardInterrupt
        return real(self, frame)

    monkeypatch.setattr(localization.SessionLoop, "submit", submit)
    out = tmp_path / "run"
    assert main(["run", "--config", str(cfg), "--output", str(out), "--quiet"]) == 130
    m = json.loads((out / "metrics.json").read_text())
    assert m["stopped"] == {"frame": 25, "error": "interrupted (Ctrl-C)"} and m["frames"] == 25
    assert len((out / "trajectory.tum").read_text().splitlines()) > 0
