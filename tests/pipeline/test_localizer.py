"""The localization loop (state machine + backend) on a simulated traversal: a map of a route, a
query that drives it again with drifting odometry, and a recognizer that names the right place
most of the time (and a random one otherwise). No images: this tests the gating and fusion."""

import numpy as np
import pytest

from frontend.base import OdometryStep
from loop_closure.base import PlaceMatch
from slam.evaluation.reloc import evaluate_relocalization
from slam.geometry import from_rotvec, inverse
from slam.pipeline.localization import Localizer, State
from slam.pipeline.settings import load_session_config


def route(n, step, turn_every=60, lateral=0.0):
    """A rectangle-ish route: straight runs with 90 deg turns spread over 6 frames."""
    poses, T = [], from_rotvec([0, 0, 0], [0, lateral, 0])
    for k in range(n):
        poses.append(T.copy())
        turn = np.radians(15) if (k % turn_every) >= turn_every - 6 else 0.0
        T = T @ from_rotvec([0, 0, turn], [step, 0, 0])
    return np.stack(poses)


class FakeRecognizer:
    """Names the reference place nearest to the query's true position; wrong with probability p."""

    name = "fake"
    ds = 5

    def __init__(self, ref, gt_query, p_wrong, rng):
        self.ref, self.gt, self.p, self.rng = ref, gt_query, p_wrong, rng

    def query(self, window):
        k = window.query_idx
        d = np.linalg.norm(self.ref[:, :2, 3] - self.gt[k, :2, 3], axis=1)
        if self.rng.random() < self.p:
            return PlaceMatch(k, int(self.rng.integers(len(self.ref))), float(self.rng.uniform(0.2, 1.0)))
        return PlaceMatch(k, int(np.argmin(d)), float(self.rng.uniform(0.5, 1.0)))


def drifting_odometry(gt, rng, yaw_bias=0.003, noise=0.02):
    steps = []
    for k in range(1, len(gt)):
        rel = inverse(gt[k - 1]) @ gt[k]
        err = from_rotvec([0, 0, yaw_bias + rng.normal(0, 0.002)], rng.normal(0, noise, 3) * [1, 1, 0.1])
        steps.append(rel @ err)
    return steps


@pytest.mark.parametrize("p_wrong", [0.0, 0.15])
def test_localizer_fuses_and_relocalizes(p_wrong):
    rng = np.random.default_rng(3)
    ref = route(300, 3.0)
    gt = route(300, 3.0, lateral=1.0) @ from_rotvec([0, 0, 0], [1.5, 0, 0])  # half a place ahead
    T_start = inverse(gt[0])  # the query's odometry frame is its first pose
    steps = drifting_odometry(gt, rng)
    cfg = load_session_config(None)
    rec = FakeRecognizer(ref, gt, p_wrong, rng)
    loc = Localizer(cfg, ref, rec, (0, 1))
    info = np.diag([1e4] * 3 + [1e2] * 3)
    online = np.full((len(gt), 4, 4), np.nan)
    claimed = np.zeros(len(gt), bool)
    for k in range(len(gt)):
        odo = None if k == 0 else OdometryStep(steps[k - 1], info, True)
        out = loc.step(k, float(k), odo, np.zeros(4, np.float32))
        if out.state is State.tracking:
            online[k], claimed[k] = out.pose, out.claimed
    odo_chain = np.stack(loc.local)
    odo_err = np.linalg.norm((inverse(T_start) @ odo_chain)[:, :2, 3] - gt[:, :2, 3], axis=1)
    m = evaluate_relocalization(online, claimed, gt)
    fused = loc.final_poses()
    fused_err = np.linalg.norm(fused[:, :2, 3] - gt[:, :2, 3], axis=1)
    assert odo_err.max() > 30.0  # the odometry alone drifts far
    assert np.sqrt(np.nanmean(fused_err**2)) < 0.25 * np.sqrt(np.mean(odo_err**2))
    assert m.time_to_first_reloc_frames is not None and m.time_to_first_reloc_frames < 15
    assert m.reloc_recall > 0.9
    assert m.reloc_precision > 0.99
    assert loc.stats.losses == 0


# --- found in a review of the loop (each failed before its fix) ---------------------------------

INFO = np.diag([1e4] * 3 + [1e2] * 3)


class _NoMatch:
    name = "none"
    ds = 5

    def query(self, w):
        return None


def test_a_session_joined_and_held_by_its_gps_is_not_lost_for_want_of_matches():
    """GPS from frame 100 on, no place match ever: one GPS join, then tracking. Before, the join
    kept the distance travelled while lost (lost in the same frame), and a session held by its
    fixes was lost again every loss.after_distance_m."""
    from slam.datasets.base import GpsFix

    gt = route(300, 3.0, turn_every=1000)
    gps = {k: GpsFix(float(k), gt[k, :3, 3].copy(), np.full(3, 1.0)) for k in range(100, 300)}
    loc = Localizer(load_session_config(None), gt, _NoMatch(), (0, 1), gps=gps)
    for k in range(300):
        odo = None if k == 0 else OdometryStep(inverse(gt[k - 1]) @ gt[k], INFO, True)
        out = loc.step(k, float(k), odo, np.zeros(4, np.float32))
    assert out.state is State.tracking and loc.losses == 0
    assert [e for e in loc.events if "relocalized" in e] and not [e for e in loc.events if "lost" in e]


def test_failed_steps_after_a_loss_stay_as_unsure_as_the_gap_is_long():
    from slam.pipeline.settings import fallback_information

    class Rec:  # the right place until frame 30, then nothing
        name = "r"
        ds = 5

        def query(self, w):
            k = w.query_idx
            return PlaceMatch(k, k, 0.9) if k < 30 else None

    ref = route(80, 3.0, turn_every=1000)
    loc = Localizer(load_session_config(None), ref, Rec(), (0, 1))
    n = loc.s.loss.after_odometry_failures
    sig = {}
    for k in range(60):
        ok = not (35 <= k < 60)
        odo = None if k == 0 else OdometryStep(inverse(ref[k - 1]) @ ref[k], INFO if ok else np.zeros((6, 6)), ok)
        loc.step(k, float(k), odo, np.zeros(4, np.float32))
        if k:
            sig[k] = 1 / np.sqrt(loc._last_step[1][3, 3])
    assert any("odometry failures in a row" in e for e in loc.events)
    lost_at = 35 + n - 1
    # the loss frame's step is the n-th failure in a row, the next the (n+1)-th (before: back to the 1st)
    for j, k in enumerate((lost_at, lost_at + 1, lost_at + 2)):
        want = 1 / np.sqrt(fallback_information(loc.s, n + j)[3, 3])
        assert sig[k] == pytest.approx(want, rel=0.05), k


def test_a_relative_position_window_across_the_sessions_start_keeps_the_paths_shape():
    """A window that spans the relocalization: one rigid motion for all its frames (before, the
    pre-session frames' chain beside the map poses put a ~580 m jump into the path)."""
    from types import SimpleNamespace

    from slam.datasets.base import GpsFix

    class Rec:
        name = "rec"
        ds = 10
        settings = SimpleNamespace(position_frame="relative")

        def __init__(self):
            self.w = {}

        def query(self, w):
            self.w[w.query_idx] = w.positions
            return None

    ref = route(300, 3.0, turn_every=1000)
    gt = from_rotvec([0, 0, 0.5], [500.0, 200.0, 0]) @ ref  # the map is far from the chain's origin
    gps = {k: GpsFix(float(k), gt[k, :3, 3].copy(), np.full(3, 1.0)) for k in range(100, 300)}
    rec = Rec()
    loc = Localizer(load_session_config(None), ref, rec, (0, 1), gps=gps)
    for k in range(115):
        odo = None if k == 0 else OdometryStep(inverse(gt[k - 1]) @ gt[k], INFO, True)
        loc.step(k, float(k), odo, np.zeros(4, np.float32))
    joined = int(next(e for e in loc.events if "relocalized" in e).split()[1].rstrip(":"))
    for k in range(joined + 1, joined + 10):
        steps = np.linalg.norm(np.diff(rec.w[k], axis=0), axis=1)
        np.testing.assert_allclose(steps, 3.0, atol=0.05)
