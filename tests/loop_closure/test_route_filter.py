"""The route filter: a Bayes filter along the reference route driven by odometry distances."""

from __future__ import annotations

import numpy as np
import pytest

from loop_closure.route_filter import (RouteFilter, RouteFilterConfig, route_arclength, step_distances,
                                       zscore_likelihood)

N = 300
PERIOD = 25  # appearance repeats every 25 places: a single frame cannot tell the copies apart


def _route(rng, stop_at=120, stop_len=8):
    """A curved reference route, 16-64 m between frames, and a station stop."""
    steps = 40.0 * (1.0 + 0.6 * rng.uniform(-1, 1, N - 1))
    steps[stop_at:stop_at + stop_len] = 0.0
    heading = np.cumsum(rng.normal(0, 0.05, N - 1))
    xy = np.zeros((N, 2))
    xy[1:] = np.cumsum(np.stack([steps * np.cos(heading), steps * np.sin(heading)], 1), 0)
    return xy


def _aliased_scores(true_idx, rng, signal=3.0):
    """Scores (M, N): the true place and every place PERIOD apart score alike (perfect aliasing),
    plus noise."""
    cls = np.arange(N) % PERIOD
    s = rng.normal(0, 1.0, (len(true_idx), N))
    s += signal * (cls[None, :] == (np.asarray(true_idx) % PERIOD)[:, None])
    return s


def _odometry_distances(xy, idx, rng, rel=0.03):
    """Step distances of a query visiting reference places idx, with a scale error and noise."""
    d = step_distances(xy[idx])
    return np.maximum(d * 1.02 * (1 + rng.normal(0, rel, len(d))) + rng.normal(0, 1.0, len(d)) * (d > 0), 0.0)


def _accuracy(idx, true_idx, tol=1, start=0):
    """Fraction of frames from ``start`` on whose top place idx (M,) is within tol of the truth."""
    return float(np.mean(np.abs(np.asarray(idx)[start:] - np.asarray(true_idx)[start:]) <= tol))


def test_odometry_along_the_route_disambiguates_aliased_places(rng):
    xy = _route(rng)
    true = np.arange(N)
    scores = _aliased_scores(true, rng)
    single = _accuracy(scores.argmax(1), true)
    assert single < 0.2  # the appearance alone picks one of 12 copies
    top = RouteFilter(xy).run(scores, _odometry_distances(xy, true, rng))
    assert _accuracy(top.idx[:, 0], true, start=30) > 0.9
    # lost at the start (flat belief), confident once relocalized
    assert top.confidence[0] < 0.1 and np.median(top.confidence[30:]) > 0.3


def test_station_stops_in_reference_and_query(rng):
    """The reference stops (8 frames at one place) and the query stands still for 10 frames
    elsewhere: the filter stays on the right places through both."""
    xy = _route(rng)
    true = np.concatenate([np.arange(0, 200), np.full(10, 200), np.arange(201, N)])
    scores = _aliased_scores(true, rng)
    top = RouteFilter(xy).run(scores, _odometry_distances(xy, true, rng))
    # at the reference stop, any of its frames is the same place
    s = route_arclength(xy)
    err_m = np.abs(s[top.idx[:, 0]] - s[true])
    assert np.mean(err_m[30:] <= 60.0) > 0.9
    assert np.all(err_m[200:210] <= 60.0)  # standing still keeps the place


def test_reverse_traversal_needs_the_turn_state(rng):
    xy = _route(rng)
    true = np.arange(N)[::-1]
    scores = _aliased_scores(true, rng)
    dist = _odometry_distances(xy, true, rng)
    both = RouteFilter(xy, RouteFilterConfig(turn=1e-3)).run(scores, dist)
    forward_only = RouteFilter(xy, RouteFilterConfig(turn=0.0)).run(scores, dist)
    assert _accuracy(both.idx[:, 0], true, start=30) > 0.9
    assert _accuracy(forward_only.idx[:, 0], true, start=30) < 0.5


def test_recovers_after_a_kidnap(rng):
    """Mid-way the query is carried 100 places back (odometry sees nothing): the kidnap mass lets
    the appearance pull the belief to the new place within a few dozen frames."""
    xy = _route(rng)
    true = np.concatenate([np.arange(0, 150), np.arange(50, 200)])
    scores = _aliased_scores(true, rng, signal=4.0)
    dist = _odometry_distances(xy, true, rng)
    dist[150] = 40.0  # one ordinary step: the jump is invisible to odometry
    top = RouteFilter(xy).run(scores, dist)
    assert _accuracy(top.idx[:150, 0], true[:150], start=30) > 0.9
    assert _accuracy(top.idx[150:, 0], true[150:], start=60) > 0.9


def test_blocks_in_row_order_equal_the_whole_matrix(rng):
    xy = _route(rng)
    scores = _aliased_scores(np.arange(N), rng)
    dist = _odometry_distances(xy, np.arange(N), rng)
    whole = RouteFilter(xy).run(scores, dist, k=3)
    blocks = RouteFilter(xy).run(((a, scores[a:a + 64]) for a in range(0, N, 64)), dist, k=3)
    np.testing.assert_array_equal(whole.idx, blocks.idx)
    np.testing.assert_allclose(whole.confidence, blocks.confidence)
    assert whole.idx.shape == (N, 3) and np.all(whole.scores[:, 0] >= whole.scores[:, 1])


def test_zscore_likelihood():
    p = zscore_likelihood(np.array([0.0, 1.0, 2.0, -np.inf, np.nan]))
    assert p[3] == 0.0 and p[4] == 0.0 and np.isclose(p.sum(), 1.0) and p[2] > p[1] > p[0]
    np.testing.assert_allclose(zscore_likelihood(np.full(4, 3.0)), 0.25)
    np.testing.assert_allclose(zscore_likelihood(np.array([np.nan, 1.0, np.nan])), 1 / 3)
    # a uniform rescaling of the scores does not change the likelihood
    s = np.random.default_rng(0).normal(size=50)
    np.testing.assert_allclose(zscore_likelihood(s), zscore_likelihood(10 * s + 3))


def test_bad_input_is_named(rng):
    xy = _route(rng)
    f = RouteFilter(xy)
    with pytest.raises(ValueError, match="one entry per reference place"):
        f.update(np.zeros(N - 1))
    with pytest.raises(ValueError, match=">= 0"):
        f.predict(-1.0)
    with pytest.raises(ValueError, match="row order"):
        f.run([(0, np.zeros((2, N))), (5, np.zeros((2, N)))], np.zeros(4))
    with pytest.raises(ValueError, match="score rows for"):
        f.run(np.zeros((3, N)), np.zeros(4))
    with pytest.raises(ValueError, match="more score rows"):
        f.run(np.zeros((5, N)), np.zeros(4))
    with pytest.raises(ValueError, match="route positions"):
        RouteFilter(np.array([[0.0, np.nan], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="trust"):
        RouteFilterConfig(trust=0.0)
    with pytest.raises(ValueError, match="kidnap"):
        RouteFilterConfig(kidnap=1.0)


def test_predict_moves_the_mean_by_the_odometry_distance_both_ways():
    """On 30 m cells, 100 steps of 10 m move a spike 1000 m forward in the forward layer and back in
    the reverse layer (sub-cell steps are not rounded away), and no mass is made or lost."""
    xy = np.stack([np.arange(200) * 240.0, np.zeros(200)], axis=1)
    f = RouteFilter(xy, RouteFilterConfig(kidnap=0.0, turn=1e-9))
    assert f.res == pytest.approx(30.0)
    x = (np.arange(f.cells) + 0.5) * f.res
    start = f.cells // 2
    f.belief = np.zeros_like(f.belief)
    f.belief[:, start] = 0.5
    for _ in range(100):
        f.predict(10.0)
    fwd, rev = f.belief
    assert np.isclose(f.belief.sum(), 1.0)
    assert (fwd * x).sum() / fwd.sum() - x[start] == pytest.approx(1000.0, abs=1.0)
    assert (rev * x).sum() / rev.sum() - x[start] == pytest.approx(-1000.0, abs=1.0)
    f.predict(0.0)
    assert np.isclose(f.belief.sum(), 1.0)
    with pytest.raises(ValueError, match="one place"):
        RouteFilter(np.zeros((5, 2)))


def test_a_stop_looks_like_the_mean_of_its_places_from_every_cell():
    """Three places at one arc length (a stop): every cell that maps to them, not only the one
    holding them, is weighed by their mean likelihood, and their mass goes to the best of them."""
    s = np.array([0, 10, 20, 30, 30, 30, 40, 50.0])
    f = RouteFilter(np.stack([s, np.zeros_like(s)], axis=1), resolution_m=2.5)
    scores = np.array([0, 0, 0, 5, 1, 3, 0, 0.0])
    like = 0.5 * zscore_likelihood(scores) + 0.5 / len(s)
    post = f.update(scores)  # from a flat belief: the cell weights are the likelihoods
    b = f.belief.sum(axis=0)
    stop_cells = np.flatnonzero(np.isin(f._nearest, [3, 4, 5]))
    assert len(stop_cells) > 1
    np.testing.assert_allclose(b[stop_cells] / b[0], like[3:6].mean() / like[0])
    assert post[3] > 0 and post[4] == 0 and post[5] == 0  # reported as the best-scoring place
