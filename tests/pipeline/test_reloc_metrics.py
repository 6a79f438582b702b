"""Relocalization metrics against hand-computed values."""

import numpy as np
import pytest

from slam.evaluation.reloc import evaluate_relocalization, pose_errors
from slam.geometry import from_rotvec, make_pose


def _poses(xs):
    return np.stack([make_pose(np.eye(3), [x, 0, 0]) for x in xs])


def test_recall_precision_and_first_frame():
    gt = _poses(np.arange(10.0))
    est = gt.copy()
    est[:, 0, 3] += [0, 0, 1, 1, 1, 6, 1, 1, 12, 1]  # frames 5 and 8 off by > 5 m
    claimed = np.array([0, 0, 1, 1, 1, 1, 1, 1, 1, 0], bool)  # frame 9 correct but not claimed
    est[~claimed] = np.nan
    m = evaluate_relocalization(est, claimed, gt)
    assert m.frames == 10 and m.claimed == 7
    assert m.reloc_recall == pytest.approx(5 / 10)
    assert m.reloc_precision == pytest.approx(5 / 7)
    assert m.time_to_first_reloc_frames == 2
    radii = {r.key: r for r in m.radii}
    assert radii["10m_20deg"].correct == 6  # frame 5 (6 m) is inside 10 m
    assert radii["1m_5deg"].correct == 5
    j = m.to_json()
    assert j["reloc_recall"] == m.reloc_recall and "5m_10deg" in j["reloc_at_radius"]


def test_rotation_counts():
    gt = _poses([0.0, 1.0])
    est = gt.copy()
    est[1] = est[1] @ from_rotvec([0, 0, np.radians(15)])
    t, r = pose_errors(est, gt)
    assert t[1] == pytest.approx(0.0) and r[1] == pytest.approx(15.0)
    m = evaluate_relocalization(est, np.ones(2, bool), gt)
    assert m.reloc_recall == pytest.approx(0.5)  # 15 deg > 10 deg


def test_never_claimed():
    gt = _poses([0.0, 1.0, 2.0])
    m = evaluate_relocalization(np.full_like(gt, np.nan), np.zeros(3, bool), gt)
    assert m.reloc_recall == 0 and m.reloc_precision == 0 and m.time_to_first_reloc_frames is None


def test_frames_without_ground_truth_are_not_judged_and_a_claim_without_a_pose_is_wrong():
    gt = _poses([0.0, 1.0, 2.0, 3.0])
    est = gt.copy()
    gt[1:3] = np.nan  # an INS gap: frames 1 and 2 cannot be judged
    m = evaluate_relocalization(est, np.ones(4, bool), gt)
    # Before: recall 0.5 (the gap counted as two misses), precision 1.0 over 2 claims
    assert m.reloc_recall == pytest.approx(1.0) and m.reloc_precision == pytest.approx(1.0)
    assert m.claimed == 2 and m.to_json()["reloc_frames_with_ground_truth"] == 2
    gt = _poses([0.0, 1.0, 2.0, 3.0])
    est = gt.copy()
    est[3] = np.nan  # claimed localized, but no pose reported: a wrong claim (it was dropped before)
    m = evaluate_relocalization(est, np.ones(4, bool), gt)
    assert m.claimed == 4 and m.reloc_precision == pytest.approx(3 / 4) and m.reloc_recall == pytest.approx(3 / 4)
