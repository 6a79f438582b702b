"""loop_closure's recognizer registry: every entry builds, and what it declares is what it does."""

import numpy as np
import pytest

from loop_closure.base import QueryWindow
from loop_closure.registry import create_recognizer, recognizer_info, recognizers


def test_every_recognizer_builds_fits_and_declares_truly():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(40, 16)).astype(np.float32)
    pos = np.cumsum(np.ones((40, 2)), axis=0)
    for name, info in recognizers().items():
        params = {"hidden": 32, "epochs": 1, "whiten": 8} if info.trained else {}
        if info.positions:
            params["position_frame"] = "absolute"  # the position input switched on
        rec = create_recognizer(name, 4, **params)
        assert info.load() is type(rec)
        assert getattr(rec, "ds", 1) == (4 if info.sequence else 1), name
        rec.fit(ref, pos if info.positions else None)
        m = rec.query(QueryWindow(ref[10:14], pos[10:14] if info.positions else None, 13))
        assert 0 <= m.ref_idx < len(ref)
        if info.trained:
            assert callable(getattr(rec, "save")) and callable(getattr(type(rec), "load")), name


def test_the_application_lists_the_registry():
    from slam.pipeline.recognition import make_recognizer
    from slam.vpr_run import METHODS

    assert METHODS == tuple(recognizers())
    assert type(make_recognizer("diagonal", 5)).__name__ == "DiagonalMatch"
    with pytest.raises(KeyError, match="choose from"):
        recognizer_info("nope")


@pytest.mark.parametrize("positions", [None, "relative"])
def test_every_recognizer_ranks_the_candidates_a_window_asks_for(positions):
    """QueryWindow.candidates = 5: the match names the best place and 4 distinct alternatives,
    in the order of the method's own score row (the row ``match`` gives for that frame)."""
    rng = np.random.default_rng(1)
    ref = rng.normal(size=(40, 16)).astype(np.float32)
    pos = np.cumsum(np.ones((40, 2)), axis=0)
    q = ref + 0.3 * rng.normal(size=ref.shape).astype(np.float32)
    for name, info in recognizers().items():
        if positions and not info.positions:
            continue
        params = {"hidden": 64, "epochs": 0, "whiten": 8} if info.trained else {}
        if positions:
            params["position_frame"] = positions
        rec = create_recognizer(name, 4, **params)
        rec.fit(ref, pos if positions else None)
        p = pos[10:14] - pos[10] if positions else None
        one = rec.query(QueryWindow(q[10:14], p, 13))
        five = rec.query(QueryWindow(q[10:14], p, 13, candidates=5))
        assert one.alternatives == () and five.ref_idx == one.ref_idx, name
        ranked = (five.ref_idx, *five.alternatives)
        assert len(ranked) == 5 and len(set(ranked)) == 5, (name, ranked)
        # the whole-traversal score row of frame 13 ranks them alike (SeqSLAM's and Delta's live
        # queries are causal, their default match centred: for Delta the causal mode's row)
        if positions is None and name != "seqslam":
            batch = rec
            if name == "delta":
                batch = create_recognizer(name, 4, mode="causal")
                batch.fit(ref, None)
            row = batch.match(q[:14])[13]
            assert np.all(np.diff(row[list(ranked)]) <= 1e-5), (name, row[list(ranked)])
