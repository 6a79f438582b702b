"""A lost session's dead-reckoned estimate: its uncertainty is the pose graph's own marginal, and
it refuses a relocalization the odometry rules out (simulated traversal, real GTSAM)."""

import gtsam
import numpy as np
import pytest

from frontend.base import OdometryStep
from loop_closure.base import PlaceMatch
from slam.geometry import from_rotvec, inverse
from slam.pipeline.dead_reckoning import DeadReckoning
from slam.pipeline.localization import Localizer, State
from slam.pipeline.settings import load_session_config

from .test_localizer import route
from .test_reacquire import _Frame, TruthVerifier

OUTAGE = range(100, 130)  # no place match at all (the recognizer has nothing): the session is lost by distance
WRONG = range(130, 145)  # then a confident, consistent run naming places 150 frames down the route
OFFSET = 150


def test_the_dead_reckoned_sigma_is_the_graphs_marginal():
    """The planar EKF prediction over a turning chain equals GTSAM's marginal of the same chain
    (a prior on the first pose, between factors with the steps' information): position within
    0.1 %, heading variance within 0.1 %."""
    rng = np.random.default_rng(0)
    T0 = from_rotvec([0, 0, 0.3], [5.0, -2.0, 0.0])
    sig0 = np.array([0.01, 0.01, 0.03, 0.5, 0.8, 0.2])  # body rotation, body translation
    cov0 = np.diag(sig0**2)
    steps = [from_rotvec([0, 0, rng.uniform(-0.15, 0.15)], [rng.uniform(1, 3), rng.uniform(-0.2, 0.2), 0.0])
             for _ in range(40)]
    infos = [np.diag(1.0 / np.array([0.002, 0.002, rng.uniform(0.005, 0.02), 0.05, rng.uniform(0.02, 0.1), 0.05]) ** 2)
             for _ in steps]

    g, vals = gtsam.NonlinearFactorGraph(), gtsam.Values()
    g.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(T0), gtsam.noiseModel.Gaussian.Covariance(cov0)))
    vals.insert(0, gtsam.Pose3(T0))
    T = T0
    dr = DeadReckoning(0, T0, cov0, np.eye(4), (0, 1), np.array([0.0, 0.0, 1.0]))
    local = np.eye(4)
    for i, (S, info) in enumerate(zip(steps, infos), start=1):
        T, local = T @ S, local @ S
        g.add(gtsam.BetweenFactorPose3(i - 1, i, gtsam.Pose3(S), gtsam.noiseModel.Gaussian.Information(info)))
        vals.insert(i, gtsam.Pose3(T))
        dr.step(i, S, info)
    cov = gtsam.Marginals(g, vals).marginalCovariance(len(steps))
    R = T[:3, :3]
    pos = (R @ cov[3:, 3:] @ R.T)[:2, :2]
    u = R.T @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(dr.P[:2, :2], pos, rtol=1e-3, atol=1e-9)
    assert dr.P[2, 2] == pytest.approx(float(u @ cov[:3, :3] @ u), rel=1e-3)
    assert dr.sigma_m == pytest.approx(float(np.sqrt(np.linalg.eigvalsh(pos).max())), rel=1e-3)
    np.testing.assert_allclose(dr.pose(local), T, atol=1e-9)  # the chain moved onto the last estimate
    with pytest.raises(ValueError, match="next step is frame 41"):
        dr.step(43, steps[0], infos[0])


class OutageThenAliased:
    """The true place, except: nothing during OUTAGE, then a wrong run during WRONG."""

    ds = 5

    def __init__(self, ref, gt):
        self.ref, self.gt = ref, gt

    def query(self, window):
        k = window.query_idx
        if k in OUTAGE:
            return None
        true = int(np.argmin(np.linalg.norm(self.ref[:, :2, 3] - self.gt[k, :2, 3], axis=1)))
        return PlaceMatch(k, (true + OFFSET) % len(self.ref) if k in WRONG else true, 0.99)


def _session(loss: dict, n=240, corrupt_at=None):
    rng = np.random.default_rng(7)
    ref, gt = route(n, 3.0), route(n, 3.0, lateral=1.0)
    cfg = load_session_config(None, {"session": {"loss": {"after_distance_m": 30.0, **loss}}})
    loc = Localizer(cfg, ref, OutageThenAliased(ref, gt), (0, 1), TruthVerifier(ref, gt), _Frame)
    info = np.diag([1e4] * 3 + [1e2] * 3)
    wrong = []  # claimed frames more than 5 m from the truth
    for k in range(n):
        odo = None
        if k > 0:
            rel = inverse(gt[k - 1]) @ gt[k] @ from_rotvec([0, 0, rng.normal(0, 0.002)], rng.normal(0, 0.02, 3))
            odo = OdometryStep(rel, info, True)
        out = loc.step(k, float(k), odo, np.zeros(4, np.float32), _Frame(k))
        if corrupt_at is not None and k == corrupt_at and loc.track.dead_reckoned is not None:
            loc.track.dead_reckoned.k -= 3  # a broken invariant: the estimate is not at this frame
        if out.state is State.tracking and out.claimed and np.linalg.norm(out.pose[:3, 3] - gt[k, :3, 3]) > 5.0:
            wrong.append(k)
    return loc, wrong


def test_a_session_lost_while_unsure_refuses_the_relocalization_its_odometry_rules_out():
    """Lost by distance during an outage of the recognizer (nothing contradicted the estimate),
    a consistent run of wrong places 450 m away is refused against the dead-reckoned estimate, and
    the session joins the map at the true place when it comes; without the estimate the same
    session relocalizes at the wrong place and claims it."""
    loc, wrong = _session({})
    assert any("lost (" in e and "without an accepted place match" in e for e in loc.events), loc.events
    assert loc.stats.refused_by_dead_reckoning >= 1
    assert any("relocalization refused" in e for e in loc.events), loc.events
    assert wrong == []
    back = [e for e in loc.events if "relocalized" in e][-1]
    assert int(back.split()[1].rstrip(":")) >= WRONG.stop  # joined on the true places after the run

    plain, wrong_plain = _session({"keep_estimate": False})
    assert plain.stats.refused_by_dead_reckoning == 0
    assert len(wrong_plain) >= 5  # the test can fail: this is what the estimate prevents


def test_refused_anchors_outweigh_the_estimate_after_loss_after_rejections():
    """An estimate is evidence, not truth: after ``loss.after_rejections`` refused anchors the
    session drops it and relocalizes on the matches (as tracking is lost after as many
    contradicting matches)."""
    loc, wrong = _session({"after_rejections": 3})
    assert loc.stats.refused_by_dead_reckoning == 3
    assert any("dead-reckoned estimate dropped (3 anchors refused)" in e for e in loc.events), loc.events
    assert wrong  # here the matches were the wrong ones


def test_an_estimate_out_of_step_with_the_frames_is_dropped_and_said():
    """The estimate is stepped with each frame's odometry; one that is not at the frame before (a
    broken invariant) gates nothing and says so in the events (and the log), not silently."""
    loc, _ = _session({})
    lost = next(int(e.split()[1].rstrip(":")) for e in loc.events if "lost (" in e)
    broken, _ = _session({}, corrupt_at=lost + 1)
    assert any(f"frame {lost + 2}: the dead-reckoned estimate dropped (it was at frame {lost - 2}, not {lost + 1})" in e
               for e in broken.events), broken.events
    assert broken.stats.refused_by_dead_reckoning == 0 and loc.stats.refused_by_dead_reckoning >= 1
