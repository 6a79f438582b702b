"""Place-recognition metrics on hand-made cases (recall over all queries; sklearn AP beside)."""

from __future__ import annotations

import numpy as np
import pytest

from slam.evaluation.place import (
    auc_all_queries,
    correct_by_distance,
    correct_by_frames,
    gt_index_from_positions,
    place_metrics,
    pr_curve,
    precision_at_100_recall,
    tolerance_frames,
)


def test_perfect_matches_give_auc_one():
    conf = np.linspace(1.0, 0.1, 20)
    m = place_metrics(np.ones((20, 10), bool), conf, 12)
    assert m.auc == pytest.approx(1.0)
    assert m.average_precision == pytest.approx(1.0)
    assert m.recall_at_1 == m.recall_at_5 == m.recall_at_10 == 1.0
    assert m.precision_at_100_recall == 1.0
    assert m.frames == 20 and m.correct == 20


def test_all_wrong_gives_zero():
    m = place_metrics(np.zeros((7, 1), bool), np.arange(7.0), 12)
    assert m.auc == 0.0 and m.average_precision == 0.0 and m.recall_at_1 == 0.0
    assert m.precision_at_100_recall == 0.0
    assert m.recall_at_5 is None  # k = 1 cannot tell recall@5


def test_reversed_confidence_is_penalised():
    # Half the matches correct; the correct ones carry the LOWEST confidence.
    correct = np.r_[np.zeros(5, bool), np.ones(5, bool)]
    conf = np.arange(10.0, 0.0, -1.0)
    good = auc_all_queries(conf[::-1], correct)  # correct ones first
    bad = auc_all_queries(conf, correct)
    assert good == pytest.approx(0.5)  # precision 1 up to recall 0.5
    # Reversed: recall rises only after the 5 wrong ones, at precision 1/6 .. 5/10.
    p = np.array([1 / 6, 2 / 7, 3 / 8, 4 / 9, 5 / 10])
    # The curve goes (0, 1) -> (0, 0) after the wrong ones -> (0.1, 1/6) -> ... -> (0.5, 1/2).
    expected = 0.1 * (0 + p[0]) / 2 + sum(0.1 * (p[i] + p[i + 1]) / 2 for i in range(4))
    assert bad == pytest.approx(expected, abs=1e-9)
    assert bad < 0.35 * good
    m = place_metrics(correct[:, None], conf, 3)
    assert m.recall_at_1 == 0.5 and m.auc <= m.recall_at_1


def test_hand_computed_case():
    correct = np.array([1, 1, 0, 1, 0], bool)
    conf = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    curve = pr_curve(conf, correct)
    np.testing.assert_allclose(curve.recall, [0, 0.2, 0.4, 0.4, 0.6, 0.6])
    np.testing.assert_allclose(curve.precision, [1, 1, 1, 2 / 3, 3 / 4, 3 / 5])
    m = place_metrics(correct[:, None], conf, 3)
    # Trapezoids: 0.2*1 + 0.2*1 + 0 + 0.2*(2/3+3/4)/2 + 0
    assert m.auc == pytest.approx(0.4 + 0.1 * (2 / 3 + 3 / 4))
    # sklearn AP: sum (R_n - R_{n-1}) P_n with recall over the 3 correct: (1 + 1 + 3/4) / 3
    assert m.average_precision == pytest.approx((1 + 1 + 0.75) / 3)
    assert m.recall_at_1 == pytest.approx(0.6)
    assert m.precision_at_100_recall == pytest.approx(0.75)  # accept down to 0.6: 3 of 4


def test_recall_at_n_from_topk():
    c = np.zeros((4, 10), bool)
    c[0, 0] = True  # top-1
    c[1, 3] = True  # within 5
    c[2, 8] = True  # within 10
    m = place_metrics(c, np.ones(4), 12)
    assert (m.recall_at_1, m.recall_at_5, m.recall_at_10) == (0.25, 0.5, 0.75)


def test_ties_form_one_operating_point():
    # All confidences equal: one point (recall 0.5, precision 0.5), plus the (0, 1) start.
    assert precision_at_100_recall(np.ones(4), np.array([1, 0, 1, 0], bool)) == 0.5
    assert auc_all_queries(np.ones(4), np.array([1, 0, 1, 0], bool)) == pytest.approx(0.5 * (1 + 0.5) / 2)


def test_ground_truth_helpers():
    assert tolerance_frames(2) == 12 and tolerance_frames(10) == 20
    ref_idx = np.array([[5, 40], [30, 31]])
    np.testing.assert_array_equal(correct_by_frames(ref_idx, np.array([10, -1]), 5), [[True, False], [False, False]])
    ref_pos = np.c_[np.arange(10.0) * 10, np.zeros(10)]
    q = np.array([[21.0, 1.0], [88.0, 0.0]])
    np.testing.assert_array_equal(gt_index_from_positions(q, ref_pos), [2, 9])
    np.testing.assert_array_equal(correct_by_distance(np.array([2, 7]), q, ref_pos, 5.0), [True, False])


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="NaN"):
        pr_curve(np.array([np.nan, 1.0]), np.array([True, False]))
    with pytest.raises(ValueError, match="entries"):
        pr_curve(np.ones(3), np.ones(2, bool))


def test_queries_without_a_true_reference_leave_the_recall_and_stay_wrong_in_the_precision():
    # Query 0 correct (conf 0.9); query 1 has no true reference (its match, conf 0.8, is wrong);
    # query 2 wrong (conf 0.7) though it had a true reference.
    correct = np.array([True, False, False])
    conf = np.array([0.9, 0.8, 0.7])
    has = np.array([True, False, True])
    m = place_metrics(correct[:, None], conf, 3, has_truth=has)
    assert m.recall_at_1 == pytest.approx(0.5) and m.queries_with_truth == 2
    # Recall over 2: (0, 1) -> (0.5, 1) -> (0.5, 1/2) -> (0.5, 1/3): area 0.5
    assert m.auc == pytest.approx(0.5)
    old = place_metrics(correct[:, None], conf, 3)  # every query counted: recall 1/3
    assert old.recall_at_1 == pytest.approx(1 / 3) and old.auc == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="without a true reference"):
        place_metrics(np.array([[False], [True]]), np.ones(2), 3, has_truth=np.array([True, False]))
