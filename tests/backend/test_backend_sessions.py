"""Multi-session: a localization session with an unknown (and badly guessed) frame joins the map."""

from __future__ import annotations

import numpy as np
import pytest
from backend_synth import LOOP_INFO, ODO_INFO, make_pose, noisy, pos_err, relative

from backend.graph import PoseGraph
from backend.types import NodeKey, PlaceConstraint, PoseGraphParams


def route(n: int = 60) -> np.ndarray:
    """An S-shaped drive, 1 m per frame."""
    out, T = [], np.eye(4)
    for k in range(n):
        out.append(T.copy())
        T = T @ make_pose([0, 0, 0.05 * np.sin(k / 8.0)], [1.0, 0, 0])
    return np.array(out)


def two_sessions(fixed_map: bool, seed: int = 0, wrong_first_match: bool = True):
    rng = np.random.default_rng(seed)
    map_truth = route()
    # session 1 drives the same route 0.8 m to the left; its true frame is unknown to the graph
    sess_truth = np.array([T @ make_pose([0, 0, 0.02], [0, 0.8, 0]) for T in map_truth])
    T_map_s1 = sess_truth[0]  # the session's frame = its first pose
    g = PoseGraph(PoseGraphParams(fixed_map=fixed_map))
    # 1. the map: poses from the stored map, chained by its (already optimised, so confident) edges
    for k, T in enumerate(map_truth):
        g.add_node(NodeKey(0, k), T)
    for k in range(1, len(map_truth)):
        g.add_odometry(NodeKey(0, k - 1), NodeKey(0, k), relative(map_truth[k - 1], map_truth[k]), 100 * ODO_INFO)
    g.update()
    # 2. the session: a wrong guess, 50 m and 90 deg off
    guess = T_map_s1 @ make_pose([0, 0, np.pi / 2], [50.0, 0, 0])
    g.add_session_anchor(1, guess)
    g.add_node(NodeKey(1, 0), np.eye(4))
    for k in range(1, len(sess_truth)):
        odo = noisy(relative(sess_truth[k - 1], sess_truth[k]), rng, 0.01, 0.1)
        g.add_odometry(NodeKey(1, k - 1), NodeKey(1, k), odo, ODO_INFO)
        if wrong_first_match and k == 5:  # a false match to a place 30 m ahead
            g.add_place_constraint(PlaceConstraint(NodeKey(0, 35), NodeKey(1, k), np.eye(4), LOOP_INFO))
        if k % 6 == 0:
            T_ij = noisy(relative(map_truth[k], sess_truth[k]), rng, 0.005, 0.05)
            g.add_place_constraint(PlaceConstraint(NodeKey(0, k), NodeKey(1, k), T_ij, LOOP_INFO))
        g.update()
    g.update(extra_iterations=5)
    return g, map_truth, sess_truth, T_map_s1, guess


@pytest.mark.parametrize("fixed_map", [True, False])
def test_session_with_wrong_anchor_ends_in_map_frame(fixed_map):
    g, map_truth, sess_truth, T_map_s1, _ = two_sessions(fixed_map)
    assert g.is_anchored(1)
    _, P = g.trajectory(1)
    ate = float(np.sqrt(np.mean(pos_err(P, sess_truth) ** 2)))  # no alignment: map frame
    assert ate < 0.5, ate
    A = g.session_anchor(1)
    assert np.linalg.norm(A[:3, 3] - T_map_s1[:3, 3]) < 0.5
    map_err = pos_err(g.trajectory(0).poses, map_truth).max()
    assert map_err < (1e-4 if fixed_map else 0.3), map_err


def test_session_is_pending_until_matches_agree():
    g = PoseGraph(PoseGraphParams(anchor_min_votes=2))
    g.add_prior(NodeKey(0, 0), np.eye(4), np.eye(6), fixed=True)
    g.add_odometry(NodeKey(0, 0), NodeKey(0, 1), make_pose([0, 0, 0], [1, 0, 0]), ODO_INFO)
    g.update()
    guess = make_pose([0, 0, 1.0], [5, 5, 0])
    g.add_session_anchor(1, guess)
    g.add_node(NodeKey(1, 0), np.eye(4))
    g.add_odometry(NodeKey(1, 0), NodeKey(1, 1), make_pose([0, 0, 0], [1, 0, 0]), ODO_INFO)
    assert np.allclose(g.pose(NodeKey(1, 1)), guess @ make_pose([0, 0, 0], [1, 0, 0]))
    # one match does not anchor; a second agreeing one does
    g.add_place_constraint(PlaceConstraint(NodeKey(0, 0), NodeKey(1, 0), np.eye(4), LOOP_INFO))
    g.update()
    assert not g.is_anchored(1)
    g.add_place_constraint(PlaceConstraint(NodeKey(0, 1), NodeKey(1, 1), np.eye(4), LOOP_INFO))
    g.update(extra_iterations=2)
    assert g.is_anchored(1)
    assert np.allclose(g.session_anchor(1), np.eye(4), atol=1e-6)
    assert np.allclose(g.pose(NodeKey(1, 1))[:3, 3], [1, 0, 0], atol=1e-6)


def test_explicit_anchor_and_unknown_session_errors():
    g = PoseGraph()
    with pytest.raises(KeyError, match="add_session_anchor"):
        g.add_node(NodeKey(2, 0), np.eye(4))
    with pytest.raises(ValueError, match="session 0"):
        g.add_session_anchor(0)
    g.add_prior(NodeKey(0, 0), np.eye(4), np.eye(6), fixed=True)
    g.add_session_anchor(2)
    g.add_node(NodeKey(2, 0), np.eye(4))
    g.add_odometry(NodeKey(2, 0), NodeKey(2, 1), make_pose([0, 0, 0], [1, 0, 0]), ODO_INFO)
    T = make_pose([0, 0, 0.3], [10, 0, 0])
    g.anchor_session(2, T)
    g.add_place_constraint(PlaceConstraint(NodeKey(0, 0), NodeKey(2, 0), T, LOOP_INFO))
    g.update()
    assert np.allclose(g.pose(NodeKey(2, 1)), T @ make_pose([0, 0, 0], [1, 0, 0]), atol=1e-6)


def test_appearance_only_match_waits_for_the_anchor_then_applies():
    g = PoseGraph(PoseGraphParams(anchor_min_votes=1))
    g.add_prior(NodeKey(0, 0), np.eye(4), np.eye(6), fixed=True)
    for k in range(1, 4):
        g.add_odometry(NodeKey(0, k - 1), NodeKey(0, k), make_pose([0, 0, 0], [1, 0, 0]), 100 * ODO_INFO)
    g.update()
    g.add_session_anchor(1)
    g.add_node(NodeKey(1, 0), np.eye(4))
    # odometry says 3 m, the session truly drove 3 m too; the weak step leaves it free to be pulled
    g.add_odometry(NodeKey(1, 0), NodeKey(1, 1), make_pose([0, 0, 0], [2.0, 0, 0]), np.zeros((6, 6)))
    g.add_place_constraint(PlaceConstraint(NodeKey(0, 3), NodeKey(1, 1), None, position_sigma_m=0.05))
    n_before = g.num_factors
    g.update()
    assert not g.is_anchored(1)  # appearance-only matches do not vote
    g.add_place_constraint(PlaceConstraint(NodeKey(0, 0), NodeKey(1, 0), np.eye(4), LOOP_INFO))
    assert g.is_anchored(1) and g.num_factors == n_before + 2  # + the match + the anchor link
    g.update(extra_iterations=3)
    assert np.linalg.norm(g.pose(NodeKey(1, 1))[:3, 3] - [3.0, 0, 0]) < 0.1


def test_gps_fixes_anchor_a_session_once_they_span_a_plane():
    from backend.types import GpsMeasurement

    g = PoseGraph()
    g.add_prior(NodeKey(0, 0), np.eye(4), np.eye(6), fixed=True)
    g.update()
    truth = route(60)
    T_map_s = make_pose([0, 0, 1.2], [100.0, -40.0, 2.0])
    g.add_session_anchor(1)  # no guess at all
    g.add_node(NodeKey(1, 0), np.eye(4))
    rng = np.random.default_rng(7)
    for k in range(1, len(truth)):
        g.add_odometry(NodeKey(1, k - 1), NodeKey(1, k), relative(truth[k - 1], truth[k]), ODO_INFO)
        if k % 4 == 0:
            fix = (T_map_s @ truth[k])[:3, 3] + rng.normal(0, 0.3, 3)
            g.add_gps(GpsMeasurement(NodeKey(1, k), fix, np.full(3, 0.3)))
            if k == 12:  # 3 fixes along a nearly straight start: not yet
                assert not g.is_anchored(1)
        g.update()
    assert g.is_anchored(1)
    g.update(extra_iterations=3)
    est = g.trajectory(1).poses
    want = np.array([T_map_s @ T for T in truth])
    assert float(np.sqrt(np.mean(pos_err(est, want) ** 2))) < 0.5


def test_anchor_session_before_any_node():
    g = PoseGraph()
    g.add_prior(NodeKey(0, 0), np.eye(4), np.eye(6), fixed=True)
    T = make_pose([0, 0, 0.5], [3.0, 4.0, 0])
    g.add_session_anchor(1)
    g.anchor_session(1, T)
    g.add_node(NodeKey(1, 0), np.eye(4))
    assert g.is_anchored(1)
    g.add_odometry(NodeKey(1, 0), NodeKey(1, 1), make_pose([0, 0, 0], [1, 0, 0]), ODO_INFO)
    g.update()  # well posed without any place constraint: the anchor has a (weak) prior
    assert np.allclose(g.pose(NodeKey(1, 1)), T @ make_pose([0, 0, 0], [1, 0, 0]), atol=1e-6)
