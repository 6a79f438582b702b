"""The session's place-match scoring (slam.pipeline.results._place_eval) where ground truth has
gaps or the query leaves the map: what cannot be judged is left out, not counted wrong."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from slam.geometry import make_pose
from slam.pipeline.results import SessionEvaluation, _place_eval


def _poses(xs):
    return np.stack([make_pose(np.eye(3), [x, 0.0, 0.0]) for x in xs])


def _run(query_gt, ref_gt, matches):
    """matches: (query frame, map place, score, accepted) per record; tolerance 2 m."""
    recs = [SimpleNamespace(query_idx=q, ref_idx=r, score=s, accepted=a, verified=False) for q, r, s, a in matches]
    smap = SimpleNamespace(poses=ref_gt, gt_poses=ref_gt, recognizer=SimpleNamespace(ds=3))
    cfg = SimpleNamespace(session=SimpleNamespace(evaluation=SimpleNamespace(place_tolerance_m=2.0)),
                          slam=SimpleNamespace(place_recognition=SimpleNamespace(ds=3)))
    out = _place_eval("synthetic-night", "synthetic-day", query_gt, smap, cfg, SimpleNamespace(records=recs),
                      len(query_gt), SessionEvaluation())
    return out, recs


def test_a_gap_in_the_query_ground_truth_is_not_a_wrong_match():
    ref = _poses([0.0, 10.0, 20.0])
    query = _poses([0.5, 10.5, 20.5])
    matches = [(0, 0, 0.9, True), (1, 1, 0.8, True), (2, 2, 0.7, True)]
    full, _ = _run(query, ref, matches)
    assert full["accepted_matches_precision"] == 1.0 and full["place_recall_at_1"] == 1.0
    assert full["pr_auc"] == pytest.approx(1.0)
    query[1] = np.nan  # an INS gap at frame 1: its (right) match cannot be judged
    gap, recs = _run(query, ref, matches)
    # Before: precision 0.667, recall 0.667, PR-AUC 0.528
    assert gap["accepted_matches_precision"] == 1.0 and gap["place_recall_at_1"] == 1.0
    assert gap["pr_auc"] == pytest.approx(1.0)
    assert gap["place_matches_judged"] == 2 and gap["place_queries_with_true_place"] == 2
    assert recs[1].correct is False and np.isnan(recs[1].gt_distance_m)


def test_a_query_frame_off_the_map_leaves_the_recall_and_its_match_stays_wrong():
    ref = _poses([0.0, 10.0])
    query = _poses([0.5, 10.5, 50.0])  # frame 2 is 40 m from every map place
    out, _ = _run(query, ref, [(0, 0, 0.9, True), (1, 1, 0.8, True), (2, 1, 0.7, True)])
    assert out["place_queries_with_true_place"] == 2
    assert out["place_recall_at_1"] == 1.0  # 2 of the 2 that had a place to find (was 2 of 3)
    assert out["accepted_matches_precision"] == pytest.approx(2 / 3)  # the off-map match is wrong
