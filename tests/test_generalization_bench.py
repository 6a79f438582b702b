"""benchmarks/generalization.py: the row builder and the pose truth on tiny hand-made pairs (no data)."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

from conftest import REPO

pytest.importorskip("torch")


@pytest.fixture(scope="module")
def gen():
    spec = importlib.util.spec_from_file_location("bench_generalization", REPO / "benchmarks" / "generalization.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up while the class is made
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


def _poses(xy: np.ndarray, yaw_deg: np.ndarray) -> np.ndarray:
    """(N, 4, 4) cameras at (x, y, 0) looking along yaw in the x-y plane (camera z = view axis)."""
    T = np.tile(np.eye(4), (len(xy), 1, 1))
    a = np.radians(yaw_deg)
    z = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    x = np.stack([np.sin(a), -np.cos(a), np.zeros_like(a)], axis=1)
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, np.cross(z, x), z, np.c_[xy, np.zeros(len(xy))]
    return T


def _side(gen, n, poses=None):
    return gen.Traversal(f"test:{n}", n, lambda i: np.zeros((8, 8), np.uint8), poses, None if poses is None else 30.0)


def test_pose_truth_needs_position_and_viewing_direction(gen):
    ref = _side(gen, 4, _poses(np.c_[np.arange(4.0), np.zeros(4)], np.zeros(4)))  # 1 m spacing, looking +x
    qry = _side(gen, 3, _poses(np.array([[1.2, 0.0], [1.0, 0.0], [40.0, 0.0]]), np.array([0.0, 90.0, 0.0])))
    truth, tol = gen.pose_truth(ref, qry, ds=3)
    assert tol == {"metres": 13.0, "degrees": 30.0}  # (ds + 10) x 1 m; half the field of view
    assert truth.hard[0].all()  # near and looking the same way: every place within 13 m
    assert not truth.hard[1].any()  # same spot, looking 90 deg away: not the same view
    assert not truth.hard[2].any()  # 37 m beyond the last place


def test_method_rows_frame_aligned_and_metric(gen):
    rng = np.random.default_rng(0)
    n, d = 60, 32
    ref = np.cumsum(rng.normal(size=(n, d)), axis=0).astype(np.float32)
    qry = (ref + rng.normal(scale=2.0, size=ref.shape)).astype(np.float32)
    aligned = gen.Pair("tiny aligned", "test", _side(gen, n), _side(gen, n), True, "made here")
    rows = gen.method_rows(aligned, "patchnorm", ref, qry, None, ("single", "diagonal", "deepseqslam"), (3, 5))
    assert [(r["method"], r["ds"]) for r in rows] == [(m, ds) for ds in (3, 5) for m in ("single", "diagonal", "deepseqslam")]
    for r in rows:
        assert r["positions"] == "none" and r["tuned_on"] is True and r["queries_evaluated"] == n
        assert r["tolerance"] == {"frames": r["ds"] + 10} and 0.0 <= r["auc"] <= r["recall_at_1"] <= 1.0
    single = [r for r in rows if r["method"] == "single"]
    assert [r["frames_per_match"] for r in single] == [1, 1]  # one fit, judged at each ds's tolerance
    assert single[0]["fit_seconds"] == single[1]["fit_seconds"]
    deep = next(r for r in rows if r["method"] == "deepseqslam")
    assert deep["recipe"]["hidden"] > 0 and deep["recipe"]["epochs"] == 0 and deep["recipe"]["augmented_copies"] == 0
    # the state diagonal: the diagonal over the features the state holds, hidden // ds dims a frame
    # (here all but one of the reference's 32 fit); an easy pair for it too. (It differs from the
    # network at the route's first ds - 1 places, which the diagonal averages over fewer frames.)
    for r in (x for x in rows if x["method"] == "deepseqslam"):
        sd = r["state_diagonal"]
        assert sd["dims_per_frame"] == min(r["recipe"]["hidden"] // r["ds"], min(n, d) - 1)
        assert 0.0 <= sd["auc"] <= sd["recall_at_1"] <= 1.0 and sd["recall_at_1"] > 0.7
    assert next(r for r in rows if r["method"] == "diagonal")["recall_at_1"] > 0.9  # an easy pair

    # the same traversal with poses: queries beyond the reference route have no truth and drop out
    ref_poses = _poses(np.c_[np.arange(n, dtype=float), np.zeros(n)], np.zeros(n))
    q_poses = ref_poses.copy()
    q_poses[-5:, 0, 3] += 1000.0
    metric = gen.Pair("tiny metric", "test", _side(gen, n, ref_poses), _side(gen, n, q_poses), False, "made here")
    rows = gen.method_rows(metric, "patchnorm", ref, qry, None, ("diagonal",), (3,))
    assert rows[0]["queries_evaluated"] == n - 5 and rows[0]["tolerance"] == {"metres": 13.0, "degrees": 30.0}
    assert rows[0]["tuned_on"] is False


def test_the_frame_memo_renders_a_shared_reference_once(gen):
    """The day reference of three pairs and two descriptors is rendered once in the process (the
    cold grid rendered it nine times); the memo keeps the last two traversals."""
    calls = []

    def traversal(key):
        return gen.Traversal(key, 4, lambda i: calls.append((key, i)) or np.full((2, 2), i, np.uint8))

    memo = gen.FrameMemo(keep=2)
    day, night, snow = traversal("day"), traversal("night"), traversal("snow")
    for query in (night, snow):
        for _ in range(2):  # two descriptors
            for t in (day, query, day):  # reference, query, the augmented copies' reference
                image = memo.image_fn(t)
                assert [int(image(i)[0, 0]) for i in range(4)] == [0, 1, 2, 3]
    assert sorted(calls) == sorted([(k, i) for k in ("day", "night", "snow") for i in range(4)])
    memo.image_fn(night)  # night was evicted (day and snow were used last): rendered again
    assert memo.image_fn(night)(0) is not None and calls.count(("night", 0)) == 2


def test_the_grid_jobs_keep_a_shared_reference_in_one_process(gen):
    """--jobs: the pairs of one town seed (one day reference) are one job, so the frame memo still
    renders that reference once; the longest job (Nordland) starts first."""
    from argparse import Namespace

    full = Namespace(datasets=["nordland", "town", "7scenes"], quick=False)
    assert gen.jobs_of(full) == [("nordland",), ("town", 0), ("town", 1), ("town", 2), ("7scenes",)]
    assert gen.jobs_of(Namespace(datasets=["town"], quick=True)) == [("town", 0)]
    assert gen.main(["--jobs", "0", "--datasets", "nordland", "--data", "/nonexistent"]) == 2  # data checked first
