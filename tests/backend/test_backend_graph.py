"""PoseGraph: convergence to truth, robustness to a wrong loop closure, factor semantics."""

from __future__ import annotations

import numpy as np
import pytest
from backend_synth import LOOP_INFO, ODO_INFO, make_pose, max_err, noisy, pos_err, relative, square

from backend.graph import PoseGraph
from backend.types import GpsMeasurement, NodeKey, PlaceConstraint, PoseGraphParams, RobustKernel

X = lambda i: NodeKey(0, i)  # noqa: E731


def build_chain(truth, odometry, initial=None, params=None) -> PoseGraph:
    """Fixed prior on node 0, odometry between consecutive nodes, optional initial values."""
    g = PoseGraph(params)
    g.add_prior(X(0), truth[0], np.eye(6), fixed=True)
    for k in range(1, len(truth)):
        if initial is not None:
            g.add_node(X(k), initial[k])
        g.add_odometry(X(k - 1), X(k), odometry[k - 1], ODO_INFO)
    return g


def true_odometry(truth):
    return [relative(truth[k - 1], truth[k]) for k in range(1, len(truth))]


def loop(truth, i, j, kernel=RobustKernel.cauchy, T=None) -> PlaceConstraint:
    return PlaceConstraint(X(i), X(j), relative(truth[i], truth[j]) if T is None else T, LOOP_INFO, kernel=kernel)


@pytest.mark.parametrize("solver", ["isam2", "lm", "gnc"])
def test_square_loop_converges_to_truth_from_perturbed_initial_values(solver):
    # exact odometry + one loop closure; initial values perturbed by ~0.3 m / 3 deg per node
    truth = square()
    rng = np.random.default_rng(0)
    initial = [truth[0]] + [noisy(T, rng, 0.05, 0.3) for T in truth[1:]]
    g = build_chain(truth, true_odometry(truth), initial)
    assert g.add_place_constraint(loop(truth, len(truth) - 1, 0))
    g.update()
    if solver == "isam2":
        g.update(extra_iterations=10)
    else:
        stats = g.optimize_batch(solver)
        assert stats.final_error < 1e-10 < stats.initial_error
    _, P = g.trajectory(0)
    assert max_err(P, truth) < 1e-4


def test_batch_lm_stopped_by_the_iteration_cap_says_so(caplog):
    truth = square()
    rng = np.random.default_rng(0)
    initial = [truth[0]] + [noisy(T, rng, 0.05, 0.3) for T in truth[1:]]
    g = build_chain(truth, true_odometry(truth), initial, params=PoseGraphParams(batch_max_iterations=1))
    with caplog.at_level("WARNING", logger="backend.batch"):
        stats = g.optimize_batch("lm")
    assert stats.final_error > 1e-6  # one iteration from 0.3 m off: not there yet
    assert any("iteration cap" in r.getMessage() for r in caplog.records)


def test_loop_closure_halves_end_point_error_with_noisy_odometry():
    truth = square(per_side=10)
    n = len(truth)
    ratios = []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        odo = [noisy(T, rng, 0.01, 0.1) for T in true_odometry(truth)]  # matches ODO_INFO
        g = build_chain(truth, odo)
        g.update()
        before = pos_err(g.trajectory(0).poses, truth)[-1]
        g.add_place_constraint(loop(truth, n - 1, 0, kernel=RobustKernel.none))
        g.update(extra_iterations=5)
        after = pos_err(g.trajectory(0).poses, truth)[-1]
        ratios.append(after / before)
    assert np.median(ratios) < 0.5, ratios


def _wrong_loop_graph(kernel: RobustKernel) -> tuple[PoseGraph, np.ndarray]:
    truth = square(per_side=10)
    rng = np.random.default_rng(3)
    odo = [noisy(T, rng, 0.002, 0.02) for T in true_odometry(truth)]
    g = build_chain(truth, odo)
    g.update()
    g.add_place_constraint(loop(truth, len(truth) - 1, 0, kernel=kernel))  # true
    # wrong: claims node 25 (the far corner, ~14 m away) is where node 5 is
    g.add_place_constraint(loop(truth, 5, 25, kernel=kernel, T=make_pose([0, 0, 0.1], [0.5, 0, 0])))
    g.update(extra_iterations=5)
    return g, truth


@pytest.mark.parametrize("kernel", [RobustKernel.cauchy, RobustKernel.dcs])
def test_wrong_loop_closure_rejected_by_robust_kernel(kernel):
    g, truth = _wrong_loop_graph(kernel)
    assert pos_err(g.trajectory(0).poses, truth).max() < 0.5


def test_wrong_loop_closure_breaks_non_robust_graph():
    g, truth = _wrong_loop_graph(RobustKernel.none)
    assert pos_err(g.trajectory(0).poses, truth).max() > 3.0


def test_gnc_flags_the_wrong_loop_closure_as_outlier():
    g, truth = _wrong_loop_graph(RobustKernel.none)  # GNC works on the plain factors
    stats = g.optimize_batch("gnc")
    assert stats.outliers == [1]
    assert g.rejected_place_constraints() == [1]
    assert pos_err(g.trajectory(0).poses, truth).max() < 0.5


def test_chi2_gating_rejects_far_match_and_keeps_true_one():
    truth = square(per_side=10)
    rng = np.random.default_rng(4)
    odo = [noisy(T, rng, 0.01, 0.1) for T in true_odometry(truth)]
    n = len(truth)
    g = build_chain(truth[:-1], odo[:-1], params=PoseGraphParams(place_gating="chi2"))
    g.update()
    # the usual order: the new frame's odometry, then its matches, then update()
    g.add_odometry(X(n - 2), X(n - 1), odo[-1], ODO_INFO)
    assert g.add_place_constraint(loop(truth, n - 1, 0))
    assert not g.add_place_constraint(loop(truth, 5, n - 1, T=np.eye(4)))  # ~5 m away
    assert not g.add_place_constraint(loop(truth, 5, 25, T=np.eye(4)))
    assert len(g.place_constraints()) == 1
    assert g.update().rejected_constraints == 2


def test_chi2_gate_treats_a_direction_the_match_does_not_measure_as_its_factor_does():
    """A match with no information on z (singular): its factor gets the weak information there,
    and so does the gate; with the pseudo-inverse's zero variance a 2 m offset in that very
    direction read d2 = 400 (threshold 22.5) and the match was refused."""
    g = PoseGraph(PoseGraphParams(place_gating="chi2"))
    a, b = X(0), X(1)
    g.add_prior(a, np.eye(4), np.eye(6), fixed=True)
    g.add_odometry(a, b, make_pose(np.zeros(3), [1.0, 0, 0]), np.diag([1e4] * 3 + [1e2] * 3))
    g.update()
    info = np.diag([1e4, 1e4, 1e4, 1e2, 1e2, 0.0])  # [rot, trans]: nothing known about tz
    assert g.add_place_constraint(PlaceConstraint(a, b, make_pose(np.zeros(3), [1.0, 0, 2.0]), info,
                                                  kernel=RobustKernel.none))
    # the same offset in a measured direction (ty) is still refused
    assert not g.add_place_constraint(PlaceConstraint(a, b, make_pose(np.zeros(3), [1.0, 2.0, 0]), info,
                                                      kernel=RobustKernel.none))


def test_appearance_only_constraint_pulls_position_not_rotation():
    g = PoseGraph()
    g.add_prior(X(0), np.eye(4), np.eye(6), fixed=True)
    T1 = make_pose([0, 0, 0.5], [6.0, 2.0, 0.0])
    # node 1: rotation known well, position barely known
    g.add_prior(X(1), T1, np.diag([1e6] * 3 + [1e-4] * 3))
    g.add_place_constraint(PlaceConstraint(X(0), X(1), None, position_sigma_m=0.1, kernel=RobustKernel.none))
    g.update(extra_iterations=3)
    P1 = g.pose(X(1))
    assert np.linalg.norm(P1[:3, 3]) < 1e-2  # pulled onto node 0's position
    assert np.allclose(P1[:3, :3], T1[:3, :3], atol=1e-6)  # rotation untouched


def test_position_factor_jacobian_matches_finite_differences():
    import gtsam

    from backend.factors import position_between_factor

    f = position_between_factor(1, 2, gtsam.noiseModel.Isotropic.Sigma(3, 1.0))
    v = gtsam.Values()
    v.insert(1, gtsam.Pose3(gtsam.Rot3.Rodrigues(0.1, 0.2, 0.3), np.array([1.0, 2, 3])))
    v.insert(2, gtsam.Pose3(gtsam.Rot3.Rodrigues(-0.3, 0.1, 0.7), np.array([4.0, -1, 2])))
    lin = f.linearize(v)
    A = lin.jacobian()[0]
    eps = 1e-6
    num = np.zeros((3, 12))
    e0 = f.unwhitenedError(v)
    for col in range(12):
        d = np.zeros(6)
        d[col % 6] = eps
        w = gtsam.Values(v)
        k = 1 if col < 6 else 2
        w.update(k, v.atPose3(k).retract(d))
        num[:, col] = (f.unwhitenedError(w) - e0) / eps
    assert np.allclose(A, num, atol=1e-5)


def test_zero_information_odometry_is_weak_but_connected():
    truth = square()
    odo = true_odometry(truth)
    g = PoseGraph()
    g.add_prior(X(0), truth[0], np.eye(6), fixed=True)
    g.add_odometry(X(0), X(1), odo[0], ODO_INFO)
    g.add_odometry(X(1), X(2), np.eye(4), np.zeros((6, 6)))  # ok=False step: no confidence
    g.add_odometry(X(2), X(3), odo[2], ODO_INFO)
    target = truth[3][:3, 3]
    g.add_gps(GpsMeasurement(X(3), target, np.full(3, 0.05), kernel=RobustKernel.none))
    g.update(extra_iterations=3)
    assert np.linalg.norm(g.pose(X(3))[:3, 3] - target) < 0.05  # GPS wins over the weak step
    assert np.linalg.norm(g.pose(X(1))[:3, 3] - truth[1][:3, 3]) < 0.05  # node 1 not dragged


def test_gps_pulls_chain_and_marginals_shrink():
    truth = square()
    g = build_chain(truth, true_odometry(truth))
    g.update()
    k = len(truth) - 1
    cov_before = g.marginal_covariance(X(k))
    g.add_gps(GpsMeasurement(X(k), truth[k][:3, 3], np.full(3, 0.1)))
    g.update()
    cov_after = g.marginal_covariance(X(k))
    assert cov_after.shape == (6, 6)
    assert np.trace(cov_after[3:, 3:]) < 0.5 * np.trace(cov_before[3:, 3:])


def test_keys_num_factors_and_errors():
    truth = square()
    g = build_chain(truth, true_odometry(truth))
    assert g.keys(0) == list(range(len(truth)))
    assert g.num_factors == len(truth)  # prior + odometry
    with pytest.raises(KeyError, match="add_session_anchor"):
        g.keys(3)
    with pytest.raises(ValueError, match="positive semi-definite"):
        g.add_odometry(X(1), X(2), np.eye(4), -np.eye(6))
    with pytest.raises(ValueError, match="one session"):
        g.add_session_anchor(1)
        g.add_odometry(X(1), NodeKey(1, 0), np.eye(4), ODO_INFO)
    with pytest.raises(KeyError, match="does not exist"):
        g.add_place_constraint(PlaceConstraint(X(0), X(999), np.eye(4)))


def test_incremental_updates_continue_after_a_batch_solve():
    truth = square()
    n = len(truth)
    rng = np.random.default_rng(5)
    initial = [truth[0]] + [noisy(T, rng, 0.05, 0.3) for T in truth[1 : n - 4]]
    g = PoseGraph()
    g.add_prior(X(0), truth[0], np.eye(6), fixed=True)
    odo = true_odometry(truth)
    for k in range(1, n - 4):
        g.add_node(X(k), initial[k])
        g.add_odometry(X(k - 1), X(k), odo[k - 1], ODO_INFO)
    g.optimize_batch("lm")
    for k in range(n - 4, n):  # the rest arrives after the batch solve
        g.add_odometry(X(k - 1), X(k), odo[k - 1], ODO_INFO)
        g.update()
    g.add_place_constraint(loop(truth, n - 1, 0))
    g.update(extra_iterations=3)
    assert max_err(g.trajectory(0).poses, truth) < 1e-4


def test_underconstrained_graph_is_a_clear_backend_error():
    from backend.errors import BackendError

    g = PoseGraph(PoseGraphParams(auto_gauge_prior=False))
    g.add_node(X(0), np.eye(4))
    g.add_odometry(X(0), X(1), np.eye(4), ODO_INFO)
    with pytest.raises(BackendError, match="Indeterminate|prior"):
        g.update()


def test_gnc_on_a_graph_with_appearance_only_factors_is_a_clear_error():
    from backend.errors import BackendError

    g = PoseGraph()
    g.add_prior(X(0), np.eye(4), np.eye(6), fixed=True)
    g.add_prior(X(1), make_pose([0, 0, 0.5], [6.0, 2.0, 0.0]), np.eye(6))
    g.add_place_constraint(PlaceConstraint(X(0), X(1), None, position_sigma_m=0.1))
    g.update()
    with pytest.raises(BackendError, match="optimize_batch\\('lm'\\)"):
        g.optimize_batch("gnc")
    stats = g.optimize_batch("lm")  # the same graph still optimises with LM
    assert stats.final_error <= stats.initial_error


@pytest.mark.parametrize("solver", ["isam2", "lm"])
def test_attitude_prior_levels_a_rolled_chain_that_gps_cannot(solver):
    """A straight drive with GPS fixes and odometry whose first pose is rolled 20 deg about the
    direction of travel: positions cannot see that roll; the level prior (up = world z, the
    body's -y) takes it out and leaves the heading and the positions alone."""
    from scipy.spatial.transform import Rotation

    # camera-like body: z forward (world x), y down (world -z)
    R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    def pose(R, t):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return T

    truth = [pose(R0, [2.0 * k, 0.0, 0.0]) for k in range(20)]
    roll = Rotation.from_rotvec(np.radians(20.0) * np.array([1.0, 0.0, 0.0])).as_matrix()  # about world x
    results = {}
    for level in (False, True):
        g = PoseGraph()
        for k, T in enumerate(truth):
            g.add_node(X(k), pose(roll @ T[:3, :3], T[:3, 3]))
            if k:
                g.add_odometry(X(k - 1), X(k), relative(truth[k - 1], truth[k]), ODO_INFO)
            g.add_gps(GpsMeasurement(X(k), T[:3, 3], np.full(3, 0.5)))
            if level:
                g.add_attitude(X(k), np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0]), np.radians(2.0))
        g.update()
        if solver == "isam2":
            g.update(extra_iterations=10)
        else:
            g.optimize_batch("lm")
        _, P = g.trajectory(0)
        up = np.array([T[:3, :3] @ [0.0, -1.0, 0.0] for T in P])
        results[level] = (np.degrees(np.arccos(np.clip(up[:, 2], -1, 1))).max(), pos_err(P, truth).max())
    assert results[False][0] > 15.0  # without the prior the roll stays
    assert results[True][0] < 0.05 and results[True][1] < 1e-3  # 20 deg -> under 0.05 (solver tolerance)
    with pytest.raises(ValueError, match="sigma"):
        g.add_attitude(X(0), np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0]), 0.0)
