"""Place search by FAISS against the exact reference: same top-1, the bias folded in right, the
confidence from the retrieved top-K bounded by the exact softmax."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("faiss")
torch = pytest.importorskip("torch")

torch.set_num_threads(1)

from loop_closure.base import QueryWindow  # noqa: E402
from loop_closure.search import InnerProductIndex, SearchConfig, exact_topk  # noqa: E402
from loop_closure.single import SingleFrame  # noqa: E402

# above MIN_IVF_PLACES, so the inverted lists and 4-bit codes are what is tested, not a flat scan
PLACES = 2000
STRUCTURES = ("hnsw", "ivfpq")


def _route(n: int, d: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, d) reference descriptors and a noisy revisit of them."""
    rng = np.random.default_rng(seed)
    ref = rng.standard_normal((n, d)).astype(np.float32)
    return ref, (ref + 0.4 * rng.standard_normal((n, d))).astype(np.float32)


def test_auto_is_exact_below_its_threshold_and_faiss_above():
    cfg = SearchConfig()
    assert cfg.resolve(cfg.min_places - 1) == "exact" and cfg.resolve(cfg.min_places) == "faiss"
    assert SearchConfig(mode="exact").resolve(10**7) == "exact"
    with pytest.raises(ValueError, match="search must be"):
        SearchConfig(mode="annoy")
    with pytest.raises(ValueError, match="search params"):
        SingleFrame(search="faiss", search_params={"probes": 3})


def test_auto_structure_is_a_graph_up_to_its_threshold():
    from loop_closure.search import HNSW_MAX_PLACES

    cfg = SearchConfig(mode="faiss")
    assert cfg.structure_for(HNSW_MAX_PLACES) == "hnsw" and cfg.structure_for(HNSW_MAX_PLACES + 1) == "ivfpq"
    assert SearchConfig(structure="ivfpq").structure_for(10) == "ivfpq"
    with pytest.raises(ValueError, match="structure must be"):
        SearchConfig(structure="lsh")


@pytest.mark.parametrize("structure", STRUCTURES)
def test_single_frame_faiss_gives_the_exact_top1(structure):
    ref, query = _route(PLACES, 48, 0)
    exact, fast = SingleFrame(search="exact"), SingleFrame(search="faiss", search_params={"structure": structure})
    exact.fit(ref)
    fast.fit(ref)
    te, tf = exact.match_topk(query, k=3), fast.match_topk(query, k=3)
    np.testing.assert_array_equal(tf.idx[:, 0], te.idx[:, 0])
    np.testing.assert_allclose(tf.confidence, te.confidence, rtol=1e-5)  # rescored exactly: the same cosine
    index = fast.place_index()
    assert index.structure == structure and (index.nlist > 1) == (structure == "ivfpq")
    m = fast.query(QueryWindow(query[5:6], None, 5))
    assert (m.ref_idx, m.query_idx) == (int(te.idx[5, 0]), 5)


@pytest.mark.parametrize("structure", STRUCTURES)
def test_bias_is_folded_in(structure):
    """Rows of unequal norms and a bias that changes the argmax: the index follows s = w . q + b."""
    rng = np.random.default_rng(1)
    w = (rng.standard_normal((PLACES, 32)) * rng.uniform(0.5, 2.0, (PLACES, 1))).astype(np.float32)
    q = (w[:50] / np.linalg.norm(w[:50], axis=1, keepdims=True) * 3.0).astype(np.float32)
    bias = np.zeros(PLACES, np.float32)
    unbiased, _ = exact_topk(w, None, q, 1)
    # a few places none of which wins unbiased (fewer than ``candidates``: among them, exact rescoring decides)
    rival = np.setdiff1d(np.arange(1000, 1100), unbiased[:, 0])[:5]
    bias[rival] = 40.0  # far above any w . q here (|w| <= ~2 x sqrt(32) x 3)
    want, want_s = exact_topk(w, bias, q, 2)
    # the bias decides (a boosted place wins every query): the test means something
    assert np.all(np.isin(want[:, 0], rival)) and np.all(want[:, 0] != unbiased[:, 0])
    # every list probed: what is tested is the folding (and the codes + exact rescoring), not how
    # well the lists steer a MIPS with unequal norms (see loop_closure.search)
    cfg = SearchConfig(mode="faiss", nprobe=64, candidates=64, structure=structure)
    idx = InnerProductIndex(w, bias, cfg)
    assert idx.structure == "hnsw" or 1 < idx.nlist <= 64
    got, got_s = idx.search(q, 2)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(got_s, want_s, rtol=1e-5)
    # without the bias the same index class finds the unbiased argmax
    np.testing.assert_array_equal(InnerProductIndex(w, None, cfg).search(q, 1)[0], unbiased)


def _deepseqslam(search: str, structure: str = "auto", **search_params):
    from loop_closure.deepseqslam import DeepSeqSLAM

    return DeepSeqSLAM(ds=3, hidden=64, whiten=None, seed=0, search=search,
                       search_params={"structure": structure, **search_params})


@pytest.mark.parametrize("structure", STRUCTURES)
def test_deepseqslam_faiss_gives_the_exact_top1_and_a_bounded_confidence(structure):
    ref, query = _route(PLACES, 24, 2)
    exact, fast = _deepseqslam("exact"), _deepseqslam("faiss", structure)
    exact.fit(ref)
    fast.fit(ref)
    te, tf = exact.match_topk(query, k=1), fast.match_topk(query, k=1)
    np.testing.assert_array_equal(tf.idx[:, 0], te.idx[:, 0])
    # the softmax over the candidates and the estimated tail: the exact softmax over all N places
    # (here the tail is small: within 1 %); without the tail, never below it
    np.testing.assert_allclose(tf.confidence, te.confidence, rtol=0.01)
    bound = _deepseqslam("faiss", structure, tail_sample=0)
    bound.fit(ref)
    assert np.all(bound.match_topk(query, k=1).confidence >= te.confidence * (1 - 1e-5))
    for k in (0, 7, PLACES - 1):
        w = QueryWindow(query[max(0, k - 2):k + 1], None, k)
        assert fast.query(w).ref_idx == exact.query(w).ref_idx == te.idx[k, 0]


def test_topk_softmax_brackets_the_exact_softmax():
    """p^ = softmax over the K best logits: p^ >= p >= p^ S_K / (S_K + (N - K) e^{l_K}), p^ = p at K = N."""
    from loop_closure.deepseqslam.inference import softmax_topk

    rng = np.random.default_rng(3)
    logits = (rng.standard_normal((20, 500)) * 3.0).astype(np.float32)
    order = np.argsort(-logits, axis=1)
    top = np.take_along_axis(logits, order, axis=1)
    exact = torch.softmax(torch.from_numpy(logits).double(), dim=1).numpy()
    p1 = np.take_along_axis(exact, order[:, :1], axis=1)[:, 0]
    for k in (5, 40):
        ph = softmax_topk(top[:, :k])[:, 0]
        s_k = np.exp(top[:, :k].astype(np.float64) - top[:, :1]).sum(axis=1)
        lower = ph * s_k / (s_k + (500 - k) * np.exp(top[:, k - 1].astype(np.float64) - top[:, 0]))
        assert np.all(ph >= p1 * (1 - 1e-6)) and np.all(p1 >= lower * (1 - 1e-6))
    np.testing.assert_allclose(softmax_topk(top)[:, 0], p1, rtol=1e-5)


def test_the_tail_sample_estimates_the_softmax_where_every_place_is_alike():
    """Flat logits (every place about as like the query: a common component in every cosine):
    the candidates alone overstate the top-1 probability many times; with the tail sample it is
    the exact softmax within a few per cent, and exact where every place is retrieved."""
    from loop_closure.deepseqslam.inference import softmax_topk, softmax_with_tail

    rng = np.random.default_rng(5)
    n, d, b, k = 5000, 32, 40, 16
    w = rng.standard_normal((n, d)).astype(np.float32) * 0.05
    bias = np.zeros(n, np.float32)
    h = rng.standard_normal((b, d)).astype(np.float32)
    logits = h @ w.T
    order = np.argsort(-logits, axis=1)[:, :k]
    top = np.take_along_axis(logits, order, axis=1)
    exact = torch.softmax(torch.from_numpy(logits).double(), dim=1).numpy()
    p1 = np.take_along_axis(exact, order[:, :1], axis=1)[:, 0]
    ids = np.sort(rng.choice(n, 1024, replace=False))
    est = softmax_with_tail(top, order, h, n, (ids, w[ids], bias[ids]))[:, 0]
    assert np.all(softmax_topk(top)[:, 0] > 20 * p1)  # the candidates alone
    np.testing.assert_allclose(est, p1, rtol=0.05)
    full = np.argsort(-logits, axis=1)
    np.testing.assert_allclose(softmax_with_tail(np.take_along_axis(logits, full, axis=1), full, h, n,
                                                 (ids, w[ids], bias[ids]))[:, 0], p1, rtol=1e-5)
    with pytest.raises(ValueError, match="tail_sample"):
        from loop_closure.search import SearchConfig

        SearchConfig(tail_sample=-1)


def test_deepseqslam_index_follows_the_head_bias():
    """A bias written into the trained head after the index was built: the index is rebuilt and the
    bias is folded in (the winning place changes)."""
    ref, query = _route(PLACES, 24, 4)
    # the lists: one place whose bias dwarfs every w . q is an isolated point of the reduced
    # space, which a graph's greedy search reaches from only some queries (loop_closure.search)
    fast = _deepseqslam("faiss", "ivfpq")
    fast.fit(ref)
    before = fast.match_topk(query[:40], k=1).idx[:, 0]
    with torch.no_grad():
        fast.net.head.bias[123] = 1e3
    after = fast.match_topk(query[:40], k=1)
    assert np.any(before != 123) and np.all(after.idx[:, 0] == 123)
    np.testing.assert_allclose(after.confidence, 1.0, rtol=1e-6)


def test_benchmarks_print_their_faiss_records():
    """benchmarks/matching_scale.py's FAISS rows and benchmarks/deepseqslam_query.py --check (small)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]

    def rows(args: list[str]) -> list[dict]:
        p = subprocess.run([sys.executable, *args], cwd=repo, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-2000:]
        return [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]

    (r,) = rows(["benchmarks/matching_scale.py", "--json", "--frames", "1500", "--dim", "32", "--pca", "0",
                 "--methods", "single-faiss", "--exact-sample", "300", "--threads", "1"])
    assert r["exact_sample"] == 300 and r["top1_agreement"] >= 0.95 and r["index_build_seconds"] > 0
    assert r["index"].startswith("HNSW32,Flat") and r["exact_ratio"] > 0 and r["peak_rss_mb"] > 0
    (q,) = rows(["benchmarks/deepseqslam_query.py", "--places", "80", "--frames", "30", "--hidden", "64", "--ds", "4",
                 "--dim", "32", "--check"])
    assert q["same_top1_as_match_topk"] and q["max_abs_confidence_diff"] < 1e-4 and q["ms_per_query_median"] > 0
