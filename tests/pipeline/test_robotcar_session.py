"""`slam run --sequence robotcar-night` end to end on a MOVING RobotCar-format traversal pair.

The data (tests/datasets/fixtures_robotcar.write_robotcar_moving) is the embedded town driven by
day (150 frames at 4 Hz, ~330 m) and by night (137 frames, ~290 m, starting 27 m further along, in
another lane position), written in the SDK's formats: raw GBRG 1280x960 stereo PNGs, INS ground
truth from the town's true trajectory, the town's noisy 1 Hz GPS, and a vo/vo.csv drifting as
stereo VO does (2 % scale, 0.03 deg/m heading). The session maps the day (its VO + GPS), trains
DeepSeqSLAM on it and localizes the night in that map with the dataset's VO
(``--odometry dataset``: the stereo frontend loses track on 3 m frame steps, see the fixture).

Measured (2 shared cores; the bounds leave ~1.8x margin, see each assertion):
fused ATE 2.76 m in the map frame (no alignment) vs 2.72 m for the se3-aligned odometry chain;
reloc recall 0.839 / precision 1.000 (against the body-frame ground truth: the loader's camera
poses turned with the rig's T_body_left, a 120 deg axis permutation for RobotCar);
relocalized at frame 22, 115 of 137 frames claimed, 84 % of all frames claimed within the 8.5 m
place tolerance, claimed errors at most 5.9 m. A false relocalization (e.g. imprinted DeepSeqSLAM
or SeqSLAM, which lock onto the wrong place while the car pulls away from rest) gives 49-128 m;
a session that never relocalizes has no fused ATE at all.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from slam.cli import main

from datasets.fixtures_robotcar import write_robotcar_moving  # tests/ is on sys.path (conftest rootdir)

DAY_FRAMES = 150


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("robotcar_moving")
    trav = write_robotcar_moving(root / "data" / "robotcar", day_frames=DAY_FRAMES)
    cfg = root / "cfg.yaml"
    # No session.* keys. The recognizer is pinned to the recipe these bounds were measured with
    # (512 units, 10 gradient epochs, rotation layout, centred, 64 dims; no augmented copies): this test is
    # about the RobotCar formats end to end. The default imprinted recipe on this traversal: place
    # PR-AUC 0.74 (0.36 pinned), but a consistently shifted run of matches relocalizes it 31 m off
    # at frame 7 (reloc recall / precision 0.66 / 0.80 at 8.5 m / 10 deg): README, issue 13.
    cfg.write_text(f"output: {{root: {root / 'results'}}}\ntraining: {{epochs: 10}}\n"
                   "place_recognition: {params: {hidden: 512, integrator_layout: rotation, center: true, whiten: 64}}\n"
                   "session: {mapping: {augment_copies: 0}}\n")
    out = root / "out"
    rc = main(["run", "--sequence", "robotcar-night", "--data-root", str(root / "data"), "--output", str(out),
               "--quiet", "--odometry", "dataset", "--config", str(cfg)])
    m, frames = {}, []
    if rc == 0:
        m = json.loads((out / "metrics.json").read_text())
        with open(out / "frames.csv") as f:
            frames = list(csv.DictReader(f))
    return rc, m, frames, out, trav


def _path_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def test_written_traversal_is_what_the_loader_reads(session):
    """The loader's ground truth (INS chain through the SDK extrinsics) is the town's true
    trajectory, and the traversal moves."""
    from slam.datasets.robotcar import open_robotcar

    *_, trav = session
    night = trav["night"]
    ds = open_robotcar(night.path)
    assert len(ds) == len(night.gt) == 137
    np.testing.assert_allclose(np.stack(ds.gt.poses), night.gt, atol=1e-3)  # csv rounding: 0.1 mm
    assert _path_length(night.gt[:, :3, 3]) > 250.0
    assert ds.rig.baseline == pytest.approx(0.24, abs=1e-3)
    f = ds[60]
    assert f.images["left"].shape == (960, 1280, 3) and f.images["left"].std() > 10  # a scene, not a blank
    assert len(ds.gps_track()) >= 30  # 1 Hz fixes over 34 s


def test_localizes_a_moving_night_traversal(session):
    rc, m, frames, out, trav = session
    assert rc == 0
    assert m["frames"] == 137 and m["reference"] == "robotcar-day" and m["odometry"] == "dataset"
    # the trajectory moved: the written ground truth and the estimate both cover ~290 m
    fused = np.loadtxt(out / "trajectory.tum")[:, 1:4]
    assert len(fused) == 137 and _path_length(fused) > 250.0
    # fused ATE in the map frame, NO alignment: measured 2.78 m. 5 m is 1.8x that and below the
    # 8.5 m place tolerance; a false relocalization gives >= 49 m, none gives no ATE (None)
    ate, odo = m["ate_rmse_m"], m["ate_rmse_odometry_only_m"]
    assert ate is not None and np.isfinite(ate) and ate <= 5.0, m
    assert m["ate_coverage"] == 1.0
    # against the odometry chain se3-aligned to ground truth (an oracle placement; measured
    # 2.72 m, ratio 1.02): localizing in the map must place it about as well as the oracle does
    assert ate <= 1.5 * odo, (ate, odo)
    # relocalized soon after the car pulls away (measured frame 22, 8 consistent matches)
    assert m["relocalizations"] >= 1 and m["tracking_losses"] == 0
    assert m["time_to_first_claim_frames"] is not None and m["time_to_first_claim_frames"] <= 40
    assert m["accepted_matches"] >= 30 and m["accepted_matches_precision"] >= 0.9, m
    assert m["pr_auc"] > 0.25  # measured 0.41


def test_claimed_frames_are_within_the_place_tolerance(session):
    """Relocalization recall from the per-frame translation errors (frames.csv): a frame counts
    when it is claimed and within the 8.5 m place tolerance (measured 0.84; floor 0.6), and no
    claimed frame is far off (measured at most 5.9 m)."""
    _, m, frames, _, _ = session
    claimed = np.array([r["claimed"] == "1" for r in frames])
    err = np.array([float(r["trans_err_m"]) if r["trans_err_m"] else np.nan for r in frames])
    tol = float(m["reloc_radius"].split(" m")[0])
    assert 5.0 < tol < 15.0  # the scale derived from the day's stereo depth (measured 8.5 m)
    with np.errstate(invalid="ignore"):
        recall = float(np.mean(claimed & (err <= tol)))
    assert recall >= 0.6, recall
    assert np.nanmax(err[claimed]) <= tol


def test_reloc_recall_of_metrics(session):
    _, m, *_ = session
    assert m["reloc_recall"] >= 0.6 and m["reloc_precision"] >= 0.9, m
