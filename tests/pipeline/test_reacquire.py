"""Relocalization with verified matches, map tracking and the growing odometry fallback, on a
simulated traversal (no images: a fake recognizer and a fake geometric verifier)."""

from dataclasses import dataclass

import numpy as np
import pytest

from frontend.base import OdometryStep
from loop_closure.base import PlaceMatch
from slam.evaluation.reloc import evaluate_relocalization
from slam.geometry import from_rotvec, inverse
from slam.pipeline.localization import Localizer, State
from slam.pipeline.relocalize import consistent_anchor
from slam.pipeline.settings import MOVED_KEYS, fallback_information, load_session_config


def nested(flat: dict) -> dict:
    """The ``session:`` overrides of the flat names the tests read best (MOVED_KEYS: their groups)."""
    out: dict = {}
    for k, v in flat.items():
        group, name = MOVED_KEYS[k].split(".")
        out.setdefault(group, {})[name] = v
    return out
from .test_localizer import route

WRONG_RUN = 13  # frames 0..12: a confidently, consistently wrong run of matches (perceptual aliasing)
OFFSET = 150  # ... naming the places 150 frames further down the route


class AliasedRecognizer:
    """The true place, except a wrong run at the start (and ``outage`` frames naming far places)."""

    ds = 5

    def __init__(self, ref, gt, outage=range(0)):
        self.ref, self.gt, self.outage = ref, gt, outage

    def query(self, window):
        k = window.query_idx
        true = int(np.argmin(np.linalg.norm(self.ref[:, :2, 3] - self.gt[k, :2, 3], axis=1)))
        if k < WRONG_RUN or k in self.outage:
            return PlaceMatch(k, (true + OFFSET) % len(self.ref), 0.99)
        return PlaceMatch(k, true, 0.99)


@dataclass
class _Frame:
    index: int


@dataclass
class _Verified:
    T_query_ref: np.ndarray


class TruthVerifier:
    """Confirms a match with its true relative pose when the two places are within 3 m."""

    def __init__(self, ref, gt):
        self.ref, self.gt, self.calls = ref, gt, 0

    def verify(self, query, ref):
        self.calls += 1
        k, r = query.index, ref.index
        if np.linalg.norm(self.ref[r, :3, 3] - self.gt[k, :3, 3]) > 3.0:
            return None
        return _Verified(inverse(self.gt[k]) @ self.ref[r])


def run(session: dict, n=200, outage=range(0), odo_fail=range(0), verifier=True, trans_sigma_m=0.1):
    rng = np.random.default_rng(5)
    ref = route(n, 3.0)
    gt = route(n, 3.0, lateral=1.0)
    cfg = load_session_config(None, {"session": nested(session)})
    ver = TruthVerifier(ref, gt) if verifier else None
    loc = Localizer(cfg, ref, AliasedRecognizer(ref, gt, outage), (0, 1), ver, _Frame)
    info = np.diag([1e4] * 3 + [trans_sigma_m**-2] * 3)
    online = np.full((n, 4, 4), np.nan)
    claimed = np.zeros(n, bool)
    for k in range(n):
        odo = None
        if k > 0:
            rel = inverse(gt[k - 1]) @ gt[k] @ from_rotvec([0, 0, rng.normal(0, 0.002)], rng.normal(0, 0.02, 3))
            # a failed step: the constant-velocity guess of a straight road
            odo = OdometryStep(from_rotvec([0, 0, 0], [3.0, 0, 0]), np.zeros((6, 6)), False) if k in odo_fail else \
                OdometryStep(rel, info, True)
        out = loc.step(k, float(k), odo, np.zeros(4, np.float32), _Frame(k))
        if out.state is State.tracking:
            online[k], claimed[k] = out.pose, out.claimed
    return evaluate_relocalization(online, claimed, gt), loc


def test_fallback_information_grows_with_failures_in_a_row():
    s = load_session_config(None, {"session": nested({"fallback_rot_sigma_rad": 0.02, "fallback_trans_sigma_m": 0.4})}).session
    one, four = fallback_information(s, 1), fallback_information(s, 4)
    assert np.allclose(np.sqrt(1 / np.diag(one)), [0.02] * 3 + [0.4] * 3)
    assert np.allclose(np.diag(one) / np.diag(four), 16.0)


def test_fallback_from_the_measured_gap_errors_sums_to_the_bound():
    """With a measured gap model, n failed steps in a row accumulate (in variance) exactly the
    measured bound after n guesses, and past the measured gaps the bound keeps growing."""
    gap_r, gap_t = [0.01, 0.03, 0.06], [0.2, 0.5, 0.9]
    s = load_session_config(None, {"session": nested({"fallback_gap_rot_rad": gap_r, "fallback_gap_trans_m": gap_t})}).session
    sig = np.array([np.sqrt(1 / np.diag(fallback_information(s, n)))[[0, 3]] for n in range(1, 6)])  # (5, 2)
    cum = np.sqrt(np.cumsum(sig**2, axis=0))
    np.testing.assert_allclose(cum[:3, 0], gap_r, rtol=1e-9)
    np.testing.assert_allclose(cum[:3, 1], gap_t, rtol=1e-9)
    np.testing.assert_allclose(cum[3:, 0], [0.09, 0.12], rtol=1e-9)  # linear growth of the last step
    # a bound that stops growing (rotation saturating at pi) never makes a guessed step surer
    # than the first one
    s3 = load_session_config(None, {"session": nested({"fallback_gap_rot_rad": [1.6, 2.7, 2.7, 2.7]})}).session
    assert [np.sqrt(1 / fallback_information(s3, n)[0, 0]) for n in (3, 4, 6)] == pytest.approx([1.6] * 3)
    # an explicit sigma still wins over the measured model
    s2 = load_session_config(None, {"session": nested({"fallback_gap_rot_rad": gap_r, "fallback_rot_sigma_rad": 0.5})}).session
    assert np.sqrt(1 / fallback_information(s2, 2)[0, 0]) == pytest.approx(1.0)


def test_consistent_anchor_finds_the_agreeing_subset():
    ref = route(60, 3.0)
    T = from_rotvec([0, 0, 0.4], [10.0, -5.0, 0])
    local = inverse(T) @ ref[:20]  # the odometry of 20 frames at places 0..19, in another frame
    places = ref[:20].copy()
    places[[3, 11]] = ref[[45, 50]]  # two wrong matches
    fit = consistent_anchor(local, places, (0, 1), window=12, rms_m=2.0)
    assert fit is not None and fit.n == 18 and np.allclose(fit.T_map_session, T, atol=1e-6)
    assert consistent_anchor(local, places, (0, 1), window=19, rms_m=2.0) is None


def test_a_verified_match_relocalizes_sooner_and_the_wrong_run_is_never_claimed():
    # the appearance + verified-window mechanism alone (geometric relocalization off)
    slow, _ = run({"consistency_window": 16, "geometric_relocalization": 0})
    fast, loc = run({"consistency_window": 16, "consistency_window_verified": 6, "geometric_relocalization": 0})
    for m in (slow, fast):
        assert m.reloc_precision == 1.0  # the 13 agreeing wrong matches never anchored the session
    assert fast.time_to_first_reloc_frames < slow.time_to_first_reloc_frames
    assert fast.time_to_first_reloc_frames <= WRONG_RUN + 8
    assert loc.stats.relocalizations == 1
    # without a verifier the short window is not enough
    unverified, _ = run({"consistency_window": 16, "consistency_window_verified": 6}, verifier=False)
    assert unverified.time_to_first_reloc_frames == slow.time_to_first_reloc_frames


def test_agreeing_verified_poses_relocalize_on_their_own():
    """Geometry decides where the sensor allows: 3 verified matches with agreeing anchors relocalize
    without any appearance consistency window (the default), and never on the wrong run."""
    slow, _ = run({"consistency_window": 16, "geometric_relocalization": 0})
    geo, loc = run({"consistency_window": 16})
    assert geo.reloc_precision == 1.0
    assert geo.time_to_first_reloc_frames < slow.time_to_first_reloc_frames
    assert any("verified matches with agreeing anchors" in e for e in loc.stats.events)
    # no verifier, no geometry: the appearance window decides, as before
    unverified, _ = run({"consistency_window": 16}, verifier=False)
    assert unverified.time_to_first_reloc_frames == slow.time_to_first_reloc_frames


def test_an_unsure_estimate_verifies_every_match_a_sure_one_keeps_the_cadence():
    """verification.every_above_claim_share: while the estimate's sigma is above that share of the
    claim sigma (an odometry that drifts metres a frame, as GPS differences do) every accepted
    match is verified, not every 5th: there a verification decides whether the pose is claimed.
    With a precise odometry the estimate never gets there and the cadence alone runs."""
    def calls(session, **kw):
        m, loc = run(session, **kw)
        return m, loc.policy.verifier.calls, loc.stats.verified

    sure_on = calls({})
    sure_off = calls({"every_above_claim_share": 0.0})
    assert sure_on[1:] == sure_off[1:]  # nothing changes where the estimate is sure
    weak = {"trans_sigma_m": 2.0}
    on, n_on, v_on = calls({}, **weak)
    off, n_off, v_off = calls({"every_above_claim_share": 0.0}, **weak)
    assert v_on > 1.5 * v_off and n_on > n_off  # measured: 65 verified against 33
    assert on.reloc_precision >= off.reloc_precision and on.reloc_recall >= off.reloc_recall


def test_a_session_with_its_own_gps_weighs_a_verified_pose_with_the_map_poses_uncertainty():
    """The map's marginal covariance of place r is added to a verified constraint's covariance
    when the session fuses its own GPS fixes (two absolute measurements); without fixes the map
    frame is the reference and the verified information stays as it is."""
    n = 50
    ref = route(n, 3.0)
    cov = np.zeros((n, 6, 6))
    cov[:] = np.diag([1e-4] * 3 + [4.0] * 3)  # the map sure of its rotations, 2 m in position
    cfg = load_session_config(None, {})
    got = []

    def capture(loc):  # the information the graph would get (no session node needed)
        loc.track.add_constraint = lambda k, r, T, info, score: got.append(info) is None
        return loc

    T = np.eye(4)
    fixes = {0: object()}
    with_gps = capture(Localizer(cfg, ref, AliasedRecognizer(ref, ref), (0, 1), gps=fixes, map_covariances=cov))
    assert with_gps.policy.map_covariances is not None
    with_gps.policy._add_constraint(3, 3, T, 0.9)
    without = capture(Localizer(cfg, ref, AliasedRecognizer(ref, ref), (0, 1), map_covariances=cov))
    assert without.policy.map_covariances is None
    without.policy._add_constraint(3, 3, T, 0.9)
    v = with_gps.s.verification
    plain = np.linalg.inv(got[1])
    np.testing.assert_allclose(np.sqrt(np.diag(plain))[3:], v.sigma_m, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.inv(got[0]), plain + cov[3], rtol=1e-9)


def test_map_tracking_bridges_an_outage_of_recognizer_and_odometry():
    gap = range(100, 140)
    base = {"consistency_window": 16, "fallback_trans_sigma_m": 0.3, "fallback_rot_sigma_rad": 0.01,
            "lost_after_odometry_failures": 100}
    off, _ = run(base, outage=gap, odo_fail=gap)
    on, loc = run({**base, "track_map_every": 1}, outage=gap, odo_fail=gap)
    assert loc.stats.map_tracked >= 30
    assert on.reloc_precision == 1.0
    assert on.reloc_recall > off.reloc_recall + 0.1  # without it the growing sigma stops the claim


def test_appearance_constraints_count_once_per_consistency_span():
    """auto: an unverified match adds a factor only after the camera moved appearance_spacing_m
    since the last one (their errors are one shared offset until then); pose adds one per match."""
    base = {"consistency_window": 16, "appearance_spacing_m": 10.0, "verify_every": 1000}
    pose, lp = run({**base, "appearance_constraint": "pose"})
    auto, la = run({**base, "appearance_constraint": "auto"})
    appearance = lambda loc: loc.stats.accepted - loc.stats.verified
    assert appearance(la) < 0.5 * appearance(lp)  # 3 m a frame, 10 m between factors
    assert auto.reloc_precision == 1.0 and auto.reloc_recall >= pose.reloc_recall - 0.05


class TruePlaces(AliasedRecognizer):
    """Always the true place (no aliased run)."""

    def query(self, window):
        k = window.query_idx
        return PlaceMatch(k, int(np.argmin(np.linalg.norm(self.ref[:, :2, 3] - self.gt[k, :2, 3], axis=1))), 0.99)


def test_a_query_that_jumps_is_lost_and_relocalizes_again():
    """Frames of two distant stretches concatenated (places 0-79, then 140-239, as a dataset glued
    from two recordings): the odometry cannot see the jump (one failed step, the constant-velocity
    guess), the matches then contradict the estimate, the session declares itself lost and joins
    the map again within a bounded number of frames, claiming no wrong pose after that."""
    rng = np.random.default_rng(3)
    ref = route(240, 3.0)
    full = route(240, 3.0, lateral=1.0)
    JUMP = 80
    gt = np.concatenate([full[:JUMP], full[140:240]])
    n = len(gt)
    cfg = load_session_config(None, {"session": nested({"lost_after_rejections": 8})})
    loc = Localizer(cfg, ref, TruePlaces(ref, gt), (0, 1), TruthVerifier(ref, gt), _Frame)
    info = np.diag([1e4] * 3 + [1e2] * 3)
    states, claimed_ok, claimed = [], [], []
    for k in range(n):
        odo = None
        if k == JUMP:
            odo = OdometryStep(from_rotvec([0, 0, 0], [3.0, 0, 0]), np.zeros((6, 6)), False)
        elif k > 0:
            rel = inverse(gt[k - 1]) @ gt[k] @ from_rotvec([0, 0, rng.normal(0, 0.002)], rng.normal(0, 0.02, 3))
            odo = OdometryStep(rel, info, True)
        out = loc.step(k, float(k), odo, np.zeros(4, np.float32), _Frame(k))
        states.append((out.state, out.session))
        if out.state is State.tracking and out.claimed:
            claimed.append(k)
            claimed_ok.append(np.linalg.norm(out.pose[:3, 3] - gt[k, :3, 3]) < 5.0)
    before = [k for k in claimed if k < JUMP]
    assert before and max(before) == JUMP - 1  # localized up to the jump
    lost_at = next(k for k in range(JUMP, n) if states[k][0] is not State.tracking)
    assert lost_at - JUMP <= 20  # measured: 14 (8 contradicting matches after the window agrees)
    # lost by contradiction: the old estimate is not carried on to gate the relocalization
    assert loc.stats.refused_by_dead_reckoning == 0 and not any("refused" in e for e in loc.events)
    # wrong claims only between the jump and the loss (nothing tells the session sooner)
    wrong = [k for k, ok in zip(claimed, claimed_ok) if not ok]
    assert all(JUMP <= k < lost_at for k in wrong), wrong
    again = next(k for k in claimed if k > lost_at)
    assert again - JUMP <= 30  # measured: 17 (verified matches agree 3 frames after the loss)
    assert states[again][1] != states[JUMP - 1][1]  # a new session of the backend, joined to the map
    assert sum(1 for k in claimed if k >= again) >= 0.9 * (n - again)


def test_a_verified_pose_the_estimate_cannot_be_at_is_not_a_verified_constraint():
    """Tracking, a recognizer match whose verified pose disagrees with the prediction by more than
    gate_sigmas x (verified + predicted heading sigma) keeps no verification; an agreeing one does."""
    from slam.pipeline.reacquire import MatchPolicy
    from slam.pipeline.track import Track

    cfg = load_session_config(None, {"session": nested({"gate_m": 5.0, "consistency_m": 2.0})})
    ref = route(20, 3.0)
    t = Track(cfg, ref, (0, 1))
    t.new_session()
    t.add_first()
    for k in range(1, 5):
        t.add_odometry(k, inverse(ref[k - 1]) @ ref[k], np.diag([1e4] * 3 + [1e2] * 3))
    t.anchor(np.eye(4), np.diag([1e2] * 6))
    t.graph.update()
    p = MatchPolicy(cfg.session, t, 0.0)
    same = inverse(ref[4]) @ ref[5]  # T_q_r of the query at its predicted pose, matched to place 5
    assert p._agrees(t.predicted(4), 5, same)
    turned = same @ from_rotvec([0, 0, np.radians(30)], [0, 0, 0])  # a 30 deg wrong PnP solution
    assert not p._agrees(t.predicted(4), 5, turned)
    far = same @ from_rotvec([0, 0, 0], [20.0, 0, 0])  # 20 m off: beyond the place gate
    assert not p._agrees(t.predicted(4), 5, far)


class RankedAliases(AliasedRecognizer):
    """The wrong run's top-1 as AliasedRecognizer, with the place next to it and the true place
    ranked behind it (what a recognizer gives when it is confidently wrong)."""

    def query(self, window):
        m = super().query(window)
        true = int(np.argmin(np.linalg.norm(self.ref[:, :2, 3] - self.gt[m.query_idx, :2, 3], axis=1)))
        alts = (m.ref_idx + 1, true) if m.ref_idx != true else (true + 1, true + 2)
        return PlaceMatch(m.query_idx, m.ref_idx, m.score, alts[: window.candidates - 1])


@pytest.mark.parametrize("candidates", [1, 3])
def test_lost_the_next_best_places_are_verified_when_the_top_one_is_not(candidates):
    """verify_candidates: while lost, a top-1 that does not verify is followed by the next-best
    places (the neighbour of the top-1 skipped: the same view again); the true place among them
    verifies, and three such relocalize the session inside the wrong run, never on it."""
    n = 120
    ref, gt = route(n, 3.0), route(n, 3.0, lateral=1.0)
    cfg = load_session_config(None, {"session": {"relocalization": {"consistency_window": 16,
                                                                     "verify_candidates": candidates}}})
    ver = TruthVerifier(ref, gt)
    loc = Localizer(cfg, ref, RankedAliases(ref, gt), (0, 1), ver, _Frame)
    info = np.diag([1e4] * 3 + [1e2] * 3)
    online, claimed = np.full((n, 4, 4), np.nan), np.zeros(n, bool)
    for k in range(n):
        odo = OdometryStep(inverse(gt[k - 1]) @ gt[k], info, True) if k else None
        out = loc.step(k, float(k), odo, np.zeros(4, np.float32), _Frame(k))
        if out.state is State.tracking:
            online[k], claimed[k] = out.pose, out.claimed
    m = evaluate_relocalization(online, claimed, gt)
    assert m.reloc_precision == 1.0
    if candidates == 1:
        assert loc.stats.verified_alternatives == 0 and m.time_to_first_reloc_frames >= WRONG_RUN
    else:
        assert loc.stats.verified_alternatives >= 3 and m.time_to_first_reloc_frames < 5
