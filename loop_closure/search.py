"""Place search by inner product: the top-k reference places of query vectors, exact or by FAISS.

Shared by the recognizers whose score of place j is an inner product with one vector per place
plus an optional bias, s_j(q) = w_j . q + b_j: single-frame retrieval (cosine of unit
descriptors, no bias) and DeepSeqSLAM's last layer (logits = W h + b). An exact search costs
N x D per query, so matching a traversal against its own route is N^2. Two FAISS structures
(``SearchConfig.structure``), each followed by an exact rescoring of its ``candidates``:

- ``hnsw`` (the default up to ``HNSW_MAX_PLACES``): a navigable small-world graph over the
  places' full float vectors (Malkov & Yashunin 2018), ``hnsw_m`` links a node, ``ef_search``
  nodes kept in the search's beam: ~log N hops of exact distances a query, so a traversal costs
  ~N log N. Memory N x (D + 2) floats + the links; the build is ~N log N too.
- ``ivfpq``: IVF-PQ fast-scan (Andre et al. 2015): ``nlist`` ~ sqrt(N) inverted lists of 4-bit
  product codes (pq_m / 2 bytes a place); a query scans the ``nprobe`` lists nearest to it (~nprobe
  / sqrt(N) of the places) and the ``candidates`` best by code are rescored exactly. The choice
  above ``HNSW_MAX_PLACES`` (1,000,000 places: 4.9-7.2 GB, see the README), where float vectors
  and a graph build cost too much.

Maximum inner product as nearest neighbour (Bachrach et al., RecSys 2014): with x_j = [w_j, b_j]
(the bias folded in as one more dimension), M = max_j |x_j| and the reduced place vectors
r_j = [x_j, sqrt(M^2 - |x_j|^2)] (all of norm M), the query r(q) = a [q, 1, 0], a = M / |[q, 1]|,
has |r(q) - r_j|^2 = 2 M^2 - 2 a s_j(q): the L2-nearest reduced place is the best-scoring one,
whatever the rows' norms and biases.

Why a graph and not lists, measured on real states (Nordland summer -> winter, 3,576 places,
DeepSeqSLAM ds 10, 512 units, imprinted; top-1 agreement with the exact search over all
queries): a cross-season query is far from every place (its best cosine is ~0.3 above the median
place's, the runner-up within 0.03 of it in half the queries), so the lists nearest the query
often do not hold its best place: IVF-PQ at the old defaults (60 lists, nprobe 32, pq_m 32, 16
candidates) 0.60 (AUC 0.447 vs exact 0.582); the same lists holding exact floats (IVF-Flat)
0.76, and 0.96 at 48 of 60 lists (no cheaper than exact); 8-bit or OPQ codes 0.59-0.69. HNSW-Flat,
M 32: ef_search 128 / 256 / 512 -> 0.985 / 0.998 / 0.9997 (AUC 0.567 / 0.580 / 0.5815);
efConstruction 40 (FAISS's) and 80 alike; M 16 at ef 256 0.994; 8-bit or fp16 vectors in the
graph (SQ8, SQfp16) 0.997 at 5x the time (no SIMD path here). A graph's greedy search reaches
an isolated point poorly: a place whose bias alone dwarfs every w . q (1e3 against ~10) sits far
from all others in the reduced space and is found from only some queries (the lists find it).
The random states of
benchmarks/matching_scale.py (each at cosine 0.92 to its place) flatter every structure: there
IVF-PQ agrees 0.9992 at 35,768 places.

Modes (``SearchConfig.mode``): ``exact`` (the reference), ``faiss``, ``auto`` = FAISS from
``AUTO_FAISS_MIN_PLACES`` places on when faiss-cpu imports, otherwise exact (the fallback).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

SEARCH_MODES = ("exact", "faiss", "auto")
# auto switches to FAISS here, where the graph (HNSW, ef_search 256) beats the exact product even on
# random 512-d states, a graph's worst case: at 35,768 places it is 2.4 ms a query there against
# 1.4 ms exact (4,000 queries, 2 cores), and the exact cost grows with N, the graph's ~log N.
AUTO_FAISS_MIN_PLACES = 100_000
# nlist = NLIST_PER_SQRT_N sqrt(N): the build assigns N places to nlist centroids and trains a
# k-means on TRAIN_PER_LIST x nlist points (~a minute at 1M places here); a query compares with
# the nlist centroids and scans nprobe N / nlist codes (cheap at 4 bits).
NLIST_PER_SQRT_N = 1.0
TRAIN_PER_LIST = 40  # FAISS asks for >= 39 training points per list
KMEANS_ITERATIONS = 10  # FAISS's default 25: 2.5x the training time; lists only steer the scan (exact rescoring)
DEFAULT_NPROBE = 32  # see the module doc: 16 left 0.8% of DeepSeqSLAM's exact top-1s out at 35,768 places
STRUCTURES = ("auto", "hnsw", "ivfpq")
# auto's structure switch: a graph of float vectors up to here (250,000 x 514 floats is 0.5 GB and
# the build minutes on 2 cores), 4-bit codes above (1,000,000 places in 4.9-7.2 GB peak)
HNSW_MAX_PLACES = 250_000
DEFAULT_HNSW_M = 32
DEFAULT_EF_SEARCH = 256  # module doc: 0.998 of the exact top-1s on real cross-season states
FEW_QUERIES = 64  # batches smaller than this are searched on one thread
MIN_IVF_PLACES = 1024  # below: an exhaustive flat index (too few points to train lists and codes)
ADD_CHUNK = 65_536  # rows reduced and added at a time: the (N, D + 2) copy is never held whole
RESCORE_FLOATS = 1 << 21  # candidate vectors gathered at a time for rescoring (8 MB; into one reused buffer:
# a fresh (B, k, D) gather per block spends more time in page faults than in the products)


_WARNED: list[int] = []  # the missing-faiss warning is logged once, not per query


@dataclass(frozen=True)
class SearchConfig:
    """How a recognizer searches its places.

    mode: exact | faiss | auto (see the module doc); min_places: auto's switch; structure: auto
    | hnsw | ivfpq (auto: hnsw up to HNSW_MAX_PLACES places); hnsw_m, ef_search: the graph's links
    a node and search beam (at least candidates); nlist: inverted lists (None: NLIST_PER_SQRT_N
    sqrt(N)); nprobe: lists scanned per query (>= nlist: all); candidates: places rescored
    exactly per query, at least k (DeepSeqSLAM's confidence is the softmax over them and the
    tail); tail_sample: places outside the candidates scored exactly per query, a fixed uniform
    sample, to estimate the softmax's denominator beyond them (0: left out, an upper bound;
    ``loop_closure.deepseqslam.inference``); pq_m: 4-bit codes per place (pq_m / 2 bytes); seed:
    k-means seed (and the tail sample's).
    """

    mode: str = "auto"
    min_places: int = AUTO_FAISS_MIN_PLACES
    nlist: int | None = None
    nprobe: int = DEFAULT_NPROBE
    candidates: int = 16
    pq_m: int = 32
    seed: int = 0
    structure: str = "auto"
    hnsw_m: int = DEFAULT_HNSW_M
    ef_search: int = DEFAULT_EF_SEARCH
    tail_sample: int = 1024

    def __post_init__(self) -> None:
        if self.mode not in SEARCH_MODES:
            raise ValueError(f"search must be one of {', '.join(SEARCH_MODES)}, got {self.mode!r}")
        if self.structure not in STRUCTURES:
            raise ValueError(f"search structure must be one of {', '.join(STRUCTURES)}, got {self.structure!r}")
        for name in ("min_places", "nprobe", "candidates", "pq_m", "hnsw_m", "ef_search"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"search {name} must be a positive int, got {getattr(self, name)!r}")
        if not isinstance(self.tail_sample, int) or isinstance(self.tail_sample, bool) or self.tail_sample < 0:
            raise ValueError(f"search tail_sample must be an int >= 0, got {self.tail_sample!r}")
        if self.nlist is not None and (not isinstance(self.nlist, int) or self.nlist < 1):
            raise ValueError(f"search nlist must be a positive int or None, got {self.nlist!r}")

    @classmethod
    def of(cls, mode: "str | SearchConfig", params: dict | None = None) -> "SearchConfig":
        if isinstance(mode, SearchConfig):
            return mode
        try:
            return cls(mode=mode, **(params or {}))
        except TypeError as exc:
            raise ValueError(f"search params: {exc}") from None

    def resolve(self, places: int) -> str:
        """'exact' or 'faiss' for a reference of ``places`` places."""
        if self.mode == "exact" or (self.mode == "auto" and places < self.min_places):
            return "exact"
        if faiss_available():
            return "faiss"
        if self.mode == "faiss":
            raise ImportError("search='faiss' needs faiss-cpu (pip install faiss-cpu==1.16.1)")
        if not _WARNED:
            _WARNED.append(places)
            log.warning("%d places: faiss-cpu is not installed, exact search (N^2 over a traversal)", places)
        return "exact"

    def structure_for(self, places: int) -> str:
        """'hnsw' or 'ivfpq' for a FAISS index over ``places`` places."""
        if self.structure != "auto":
            return self.structure
        return "hnsw" if places <= HNSW_MAX_PLACES else "ivfpq"


def faiss_available() -> bool:
    try:
        import faiss  # noqa: F401
    except ImportError:
        return False
    return True


def exact_topk(weights: np.ndarray, bias: np.ndarray | None, queries: np.ndarray, k: int,
               block_rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The reference search: top-k of s_j(q) = w_j . q + b_j over all N places, best first.
    weights (N, D), bias (N,) or None, queries (B, D) -> idx (B, k) int64, scores (B, k) float32;
    block_rows queries at a time (default: a (B, N) block of at most 256 MB)."""
    from loop_closure.matching import topk_rows

    block_rows = block_rows or max(1, min(1024, (1 << 26) // len(weights)))
    k = min(k, len(weights))
    idx = np.empty((len(queries), k), np.int64)
    sc = np.empty((len(queries), k), np.float32)
    for a in range(0, len(queries), block_rows):
        s = queries[a:a + block_rows] @ weights.T
        if bias is not None:
            s += bias
        idx[a:a + len(s)], sc[a:a + len(s)] = topk_rows(s, k)
    return idx, sc


class InnerProductIndex:
    """A FAISS index over the places' reduced vectors (module doc): HNSW over their floats, or
    IVF-PQ fast-scan (``SearchConfig.structure``); ``search`` gives the top-k of s_j(q) =
    w_j . q + b_j among the ``candidates`` the index retrieves, rescored exactly.

    weights: (N, D) float32 (kept by reference, for rescoring: do not modify it in place);
    bias: (N,) or None. Memory (``nbytes``): HNSW holds N x (D + 2) floats + its links; IVF-PQ
    N x (pq_m / 2 bytes + an int64 id) + the lists' centroids, and below ``MIN_IVF_PLACES``
    places an exhaustive flat index (exact distances).
    """

    def __init__(self, weights: np.ndarray, bias: np.ndarray | None = None, cfg: SearchConfig | None = None) -> None:
        import faiss

        self.cfg = cfg = cfg or SearchConfig(mode="faiss")
        t0 = time.perf_counter()
        self.weights = np.ascontiguousarray(weights, dtype=np.float32)
        self.bias = None if bias is None or not np.any(bias) else np.ascontiguousarray(bias, dtype=np.float32)
        n, d = self.weights.shape
        sq = np.einsum("nd,nd->n", self.weights, self.weights, dtype=np.float64)
        if self.bias is not None:
            sq += self.bias.astype(np.float64) ** 2
        self.radius = float(np.sqrt(sq.max())) or 1.0  # M: every reduced place vector has this norm
        self._extra = np.sqrt(np.maximum(self.radius ** 2 - sq, 0.0)).astype(np.float32)
        m = cfg.pq_m
        self.structure = cfg.structure_for(n)
        self.nlist = 0
        if self.structure == "hnsw":
            self.dim = d + (self.bias is not None) + 1
            self.index = faiss.IndexHNSWFlat(self.dim, cfg.hnsw_m, faiss.METRIC_L2)
            self.index.hnsw.efSearch = max(cfg.ef_search, cfg.candidates)
        elif n < MIN_IVF_PLACES:
            self.dim = -(-(d + (self.bias is not None) + 1) // m) * m
            self.structure, self.index = "flat", faiss.IndexFlatL2(self.dim)
        else:
            self.dim = -(-(d + (self.bias is not None) + 1) // m) * m  # zero-padded to a multiple of pq_m
            nlist = cfg.nlist or int(round(NLIST_PER_SQRT_N * math.sqrt(n)))
            self.nlist = max(1, min(nlist, n // TRAIN_PER_LIST))  # >= TRAIN_PER_LIST points per list
            self.index = faiss.index_factory(self.dim, f"IVF{self.nlist},PQ{m}x4fs", faiss.METRIC_L2)
            ivf = self.index  # index_factory returns the IndexIVFPQFastScan itself
            ivf.cp.niter = KMEANS_ITERATIONS
            ivf.cp.seed = cfg.seed
            ivf.cp.min_points_per_centroid = 1  # small references: no FAISS warning on stderr
            ivf.pq.cp.min_points_per_centroid = 1
            ivf.nprobe = min(cfg.nprobe, self.nlist)
            rng = np.random.default_rng(cfg.seed)
            sample = np.sort(rng.choice(n, size=min(n, max(self.nlist, 64) * TRAIN_PER_LIST), replace=False))
            self.index.train(self._reduce_rows(sample))
        for a in range(0, n, ADD_CHUNK):
            self.index.add(self._reduce_rows(np.arange(a, min(n, a + ADD_CHUNK))))
        self.nprobe = min(cfg.nprobe, self.nlist)
        self.build_seconds = time.perf_counter() - t0
        log.info("FAISS %s over %d places (dim %d): %.1f s", self.describe(), n, self.dim, self.build_seconds)

    def describe(self) -> str:
        """The index as FAISS's factory would name it, with its search setting."""
        if self.structure == "hnsw":
            return f"HNSW{self.cfg.hnsw_m},Flat efSearch {self.index.hnsw.efSearch}"
        if self.structure == "ivfpq":
            return f"IVF{self.nlist},PQ{self.cfg.pq_m}x4fs nprobe {self.nprobe}"
        return "Flat"

    @property
    def places(self) -> int:
        return len(self.weights)

    @property
    def nbytes(self) -> int:
        """The index's codes, ids and centroids (the weights it rescores from are the caller's)."""
        if self.structure == "hnsw":  # vectors + ~2 M links a node at level 0 (+ the upper levels' few)
            return self.places * 4 * (self.dim + 2 * self.cfg.hnsw_m + 2)
        if not self.nlist:
            return self.places * 4 * self.dim
        return self.places * (self.cfg.pq_m // 2 + 8) + self.nlist * 4 * self.dim

    def _reduce_rows(self, rows: np.ndarray) -> np.ndarray:
        out = np.zeros((len(rows), self.dim), np.float32)
        d = self.weights.shape[1]
        out[:, :d] = self.weights[rows]
        if self.bias is not None:
            out[:, d] = self.bias[rows]
            d += 1
        out[:, d] = self._extra[rows]
        return out

    def _reduce_queries(self, q: np.ndarray) -> np.ndarray:
        """[q, 1, 0, ...] scaled onto the places' sphere of radius M: the same argmax (a positive
        scale), and the lists' centroids are then compared as they were for the places (an
        unscaled short query would prefer the lists whose centroids are short)."""
        out = np.zeros((len(q), self.dim), np.float32)
        d = q.shape[1]
        out[:, :d] = q
        if self.bias is not None:
            out[:, d] = 1.0
        nrm = np.linalg.norm(out, axis=1, keepdims=True)
        return out * (self.radius / np.where(nrm > 0, nrm, 1.0))

    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """queries (B, D) -> idx (B, k) int64 and exact scores (B, k) float32, best first; the
        index retrieves max(k, candidates) per query. A row whose probed lists hold fewer than k
        places is searched exactly (the fallback)."""
        q = np.ascontiguousarray(queries, dtype=np.float32)
        if q.ndim != 2 or q.shape[1] != self.weights.shape[1]:
            raise ValueError(f"queries must be (B, {self.weights.shape[1]}), got {q.shape}")
        k = min(k, self.places)
        kc = min(max(k, self.cfg.candidates), self.places)
        idx = np.empty((len(q), k), np.int64)
        sc = np.empty((len(q), k), np.float32)
        block_rows = max(1, RESCORE_FLOATS // (kc * q.shape[1]))
        buf = np.empty((min(block_rows, len(q)), kc, q.shape[1]), np.float32)  # the gathered candidates
        _, ids = self._faiss_search(self._reduce_queries(q), kc)
        for a in range(0, len(q), block_rows):
            qb, ib = q[a:a + block_rows], ids[a:a + block_rows]
            sb = self._rescore(qb, ib, buf[:len(qb)])
            order = np.argsort(-sb, axis=1, kind="stable")[:, :k]
            idx[a:a + len(qb)] = np.take_along_axis(ib, order, axis=1)
            sc[a:a + len(qb)] = np.take_along_axis(sb, order, axis=1)
        short = np.flatnonzero(idx[:, -1] < 0)
        if len(short):
            log.debug("%d queries found < %d candidates (%s): exact search", len(short), k, self.describe())
            idx[short], sc[short] = exact_topk(self.weights, self.bias, q[short], k)
        return idx, sc

    def _faiss_search(self, r: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        import faiss

        if len(r) >= FEW_QUERIES:
            return self.index.search(r, k)
        # a few queries (a live frame) on one thread: waking OpenMP's team costs more than the scan
        # (measured at 200k places, 2 busy cores: 0.5 ms a query on 1 thread, 1.6-600 ms on 2)
        threads = faiss.omp_get_max_threads()
        faiss.omp_set_num_threads(1)
        try:
            return self.index.search(r, k)
        finally:
            faiss.omp_set_num_threads(threads)

    def _rescore(self, q: np.ndarray, ids: np.ndarray, buf: np.ndarray) -> np.ndarray:
        """Exact s_j(q) of each query's candidates (B, k) (-inf where FAISS returned none, -1);
        buf: (B, k, D) float32 scratch."""
        safe = np.maximum(ids, 0)
        np.take(self.weights, safe, axis=0, out=buf)
        s = np.einsum("bkd,bd->bk", buf, q)
        if self.bias is not None:
            s += self.bias[safe]
        s[ids < 0] = -np.inf
        return s.astype(np.float32)
