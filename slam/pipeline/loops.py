"""In-session loop closures of the mapping session: the reference against itself.

A candidate (i, j), j < i - ``loop_exclude_frames``, is the recognizer's best earlier place for
frame i. It becomes a loop closure only when the frames before i agree (``consistency_window``
consecutive frames whose best places advance with them: a revisit, not one look-alike frame)
and, where images and calibration allow, when geometric verification finds the relative pose.
"""

from __future__ import annotations

import logging

import numpy as np

from slam.datasets.base import Dataset
from slam.pipeline.odometry import OdometryChain
from slam.pipeline.recognition import make_recognizer
from slam.pipeline.settings import EffectiveConfig
from slam.pipeline.stages import ProgressFn

log = logging.getLogger(__name__)

STAGE = "map: loop closures"


def loop_candidates(D: np.ndarray, cfg: EffectiveConfig) -> list[tuple[int, int, float]]:
    """(i, j, score) of frames whose best earlier place (outside the exclusion) is sequence-consistent."""
    s = cfg.session
    from loop_closure.registry import recognizer_info

    method = s.mapping.loop_method
    if not recognizer_info(method).self_search:
        method = "seqslam"  # a trained network names reference places, not earlier frames of itself
    rec = make_recognizer(method, cfg.slam.place_recognition.ds, {})
    rec.fit(D, None)
    k = min(len(D), 2 * s.mapping.loop_exclude_frames + 20)
    top = rec.match_topk(D, None, k=k)
    n = len(D)
    best_j = np.full(n, -1)
    best_s = np.full(n, -np.inf)
    for i in range(n):
        for col in range(top.idx.shape[1]):
            j = int(top.idx[i, col])
            if j < i - s.mapping.loop_exclude_frames:
                best_j[i] = j
                # the method's confidence exists for its top-1 only; deeper candidates rely on the
                # sequence consistency and the verification alone (NaN: not gated by score)
                best_s[i] = float(top.confidence[i]) if col == 0 else np.nan
                break
    out = []
    w = max(1, s.relocalization.consistency_window)
    for i in range(w - 1, n):
        if best_j[i] < 0 or best_s[i] < s.mapping.loop_min_score:  # NaN compares False: passes
            continue
        js = best_j[i - w + 1 : i + 1]
        if np.any(js < 0):
            continue
        offsets = js - np.arange(i - w + 1, i + 1)
        if np.ptp(offsets) <= 2 + w // 5:  # the earlier places advance with the frames
            out.append((i, int(best_j[i]), float(np.nan_to_num(best_s[i]))))
    return out


def find_loop_closures(ds: Dataset, chain: OdometryChain, D: np.ndarray, cfg: EffectiveConfig, verifier,
                       progress: ProgressFn | None = None) -> list[dict]:
    """Verified (or, without a verifier, sequence-consistent) loop closures as dicts
    {i, j, score, T_i_j (4x4 list or None), verified}: at most one per ``consistency_window``
    frames (neighbouring closures carry the same information)."""
    cands = loop_candidates(D, cfg)
    spacing = max(1, cfg.session.relocalization.consistency_window)
    picked, last = [], -(10**9)
    for i, j, sc in cands:
        if i - last >= spacing:
            picked.append((i, j, sc))
            last = i
    loops: list[dict] = []
    for n, (i, j, sc) in enumerate(picked):
        T = None
        if verifier is not None:
            res = verifier.verify(ds[i], ds[j])
            if progress is not None:
                progress(STAGE, n + 1, len(picked))
            if res is None:
                continue
            T = res.T_query_ref
        loops.append({"i": i, "j": j, "score": sc, "T_i_j": None if T is None else np.asarray(T).tolist(),
                      "verified": T is not None})
    if progress is not None:
        progress(STAGE, max(len(picked), 1), max(len(picked), 1))
    log.info("%s: %d loop candidates, %d checked, %d closures", ds.name, len(cands), len(picked), len(loops))
    return loops
