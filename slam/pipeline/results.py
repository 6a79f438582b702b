"""Evaluating a localization session against ground truth and writing its results folder.

Frames: ground truth is expressed in the map frame with the map's T_gt_map (fitted on the
reference only, see mapfile.gt_alignment), so the fused trajectory is scored with NO alignment: it
is a localization in the map frame. The odometry chain alone has no map frame: it is scored after
an se3 alignment to the query's ground truth (the best case for it), and says so.
Place matches are correct when the two frames' ground-truth positions are within
``session.evaluation.place_tolerance_m`` (Nordland, frame-aligned: within +-(ds + 10) frames, the paper's rule).
Query and reference ground truth must share one world frame (one route, one survey).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slam.datasets.registry import resolve_spec
from slam.errors import TrajectoryError
from slam.geometry import Trajectory, inverse
from slam.pipeline.settings import EffectiveConfig

log = logging.getLogger(__name__)


@dataclass
class SessionEvaluation:
    """Arrays behind the plots (None where there is no ground truth)."""

    gt_map: np.ndarray | None = None  # (M, 4, 4) query ground truth in the map frame
    fused: np.ndarray | None = None  # (M, 4, 4) smoothed fused poses (NaN: never localized)
    fused_err: np.ndarray | None = None  # (M,) m
    odo_aligned: np.ndarray | None = None  # (M, 4, 4) odometry chain, se3-aligned, in the map frame
    odo_err: np.ndarray | None = None
    pr: Any = None  # slam.evaluation.place.PRCurve
    gt_ref_idx: np.ndarray | None = None  # (M,) true reference place of each query
    checks: list[tuple[str, bool]] = field(default_factory=list)
    score_matrix: np.ndarray | None = None  # (M, N) the recognizer's scores over the whole query


# Relocalization radii: the main one is the place tolerance (the data's scale) and 10 deg; beside
# it the same at 0.2x / 0.4x (5 deg) and 2x (20 deg), and the fixed radii of earlier releases
# (slam.evaluation.reloc: 5 m / 10 deg and OTHER_RADII), so their numbers stay comparable.
RELOC_ROT_DEG = 10.0


def reloc_radii(tolerance_m: float) -> tuple[tuple[float, float], tuple[tuple[float, float], ...]]:
    from slam.evaluation.reloc import DEFAULT_RADIUS, OTHER_RADII

    t = float(tolerance_m)
    main = (t, RELOC_ROT_DEG)
    others = ((round(0.2 * t, 4), 5.0), (round(0.4 * t, 4), 5.0), (round(2 * t, 4), 20.0), DEFAULT_RADIUS, *OTHER_RADII)
    return main, tuple(dict.fromkeys(r for r in others if r != main))


def _frame_aligned(query: str, reference: str) -> bool:
    try:
        return resolve_spec(query).loader.name == "nordland" and resolve_spec(reference).loader.name == "nordland"
    except Exception:  # noqa: BLE001 - only decides the tolerance rule
        return False


def _finite(P: np.ndarray) -> np.ndarray:
    return np.all(np.isfinite(P.reshape(len(P), -1)), axis=1)


def _ate(est: np.ndarray, gt: np.ndarray, ts: np.ndarray, align: str):
    """ATE over the frames where both the estimate and the ground truth exist."""
    from slam.evaluation.trajectory import evaluate_trajectory

    ok = _finite(est)
    both = ok & _finite(gt)
    if both.sum() < 3:
        return None, ok
    try:
        return evaluate_trajectory(Trajectory(ts[both], est[both]), Trajectory(ts[both], gt[both]), align,
                                   max_diff=1e-6), ok
    except TrajectoryError as exc:
        log.warning("no ATE (%s): %s", align, exc)
        return None, ok


def _place_eval(query, reference, query_gt, smap, cfg, trace, frames, ev: SessionEvaluation,
                truth=None) -> dict[str, Any]:
    from slam.evaluation.place import auc_all_queries, correct_by_frames, pr_curve, tolerance_frames

    recs = trace.records
    if not recs:
        return {"pr_auc": None}
    ref_idx = np.array([r.ref_idx for r in recs])
    conf = np.array([r.score for r in recs], dtype=np.float64)
    qidx = np.array([r.query_idx for r in recs])
    out: dict[str, Any] = {}
    if truth is not None:  # a place-truth file (slam.evaluation.ground_truth.PlaceTruth), cropped to the frames
        correct = truth.soft[qidx, ref_idx] & truth.hard.any(axis=1)[qidx]
        judged = np.ones(len(recs), bool)
        n_true = int(truth.hard[:frames].any(axis=1).sum())
        dist = np.full(len(recs), np.nan)
        ev.gt_ref_idx = truth.first_hard()
        out["place_tolerance"] = f"ground-truth file {truth.label}"
        out["ground_truth"] = truth.label
    elif _frame_aligned(query, reference):
        tol = tolerance_frames(int(getattr(smap.recognizer, "ds", cfg.slam.place_recognition.ds)))
        gt_idx = np.where(qidx < len(smap.poses), qidx, -1)
        correct = correct_by_frames(ref_idx, gt_idx, tol)
        judged = np.ones(len(recs), bool)
        n_true = int(min(frames, len(smap.poses)))  # a query frame beyond the map has no true place
        ev.gt_ref_idx = np.where(np.arange(frames) < len(smap.poses), np.arange(frames), -1)
        out["place_tolerance"] = f"+-{tol} frames (frame-aligned traversals)"
        dist = np.full(len(recs), np.nan)
    elif query_gt is not None and smap.gt_poses is not None:
        from slam.evaluation.place import nearest_within

        qpos = query_gt[qidx, :3, 3]
        rpos = smap.gt_poses[:, :3, 3]
        dist = np.linalg.norm(rpos[ref_idx] - qpos, axis=1)
        tol_m = cfg.session.evaluation.place_tolerance_m
        # A match where either frame lacks ground truth cannot be judged: out of the curve and the
        # precision, not counted wrong (an INS gap is no recognition error).
        judged = np.isfinite(dist)
        with np.errstate(invalid="ignore"):
            correct = dist <= tol_m
        rok = np.isfinite(rpos).all(axis=1)
        qok = np.isfinite(query_gt[:frames, :3, 3]).all(axis=1)
        ev.gt_ref_idx = np.full(frames, -1)
        n_true = 0
        if rok.any() and qok.any():
            near, within = nearest_within(query_gt[:frames][qok, :3, 3], rpos[rok], tol_m)
            ev.gt_ref_idx[qok] = np.nonzero(rok)[0][near]
            # The recall counts the query frames that have a map place within the tolerance (the
            # VPR convention, Schubert et al. 2023: a query the map never saw has nothing to find).
            n_true = int(within.sum())
        out["place_tolerance"] = f"{cfg.session.evaluation.place_tolerance_m:g} m between the frames' ground truths"
    else:
        return {"pr_auc": None, "place_tolerance": "no ground truth"}
    for r, c, d in zip(recs, correct, dist):
        r.correct, r.gt_distance_m = bool(c), float(d)
    # Recall over the query frames that have a true place (n_true), precision over the judged
    # matches: a match of a frame with no true place is a wrong one.
    acc = np.array([r.accepted for r in recs])
    cj, kj, aj = conf[judged], correct[judged], acc[judged]
    n_recall = max(n_true, int(kj.sum()))  # a right match always has a true place: the guard keeps recall <= 1
    ev.pr = pr_curve(cj, kj, n_queries=n_recall)
    out.update({
        "pr_auc": auc_all_queries(cj, kj, n_queries=n_recall) if n_true else None,
        "place_recall_at_1": float(kj.sum() / n_true) if n_true else None,
        "place_queries_with_true_place": n_true,
        "place_matches_judged": int(judged.sum()),
        "place_matches": int(len(recs)),
        "accepted_matches": int(acc.sum()),
        "accepted_matches_precision": float(kj[aj].mean()) if aj.any() else None,
        "verified_matches": int(sum(r.verified for r in recs)),
    })
    return out


def score_matrix(smap, trace) -> np.ndarray | None:
    """The recognizer's full score matrix over the query's descriptors, with the position input it
    saw in the loop (for the plot): the rows the loop's own queries gave, else matched again."""
    if trace.score_rows is not None:
        return trace.score_rows
    try:
        return smap.recognizer.match(trace.descriptors, trace.positions)
    except (ValueError, MemoryError) as exc:
        log.warning("no score matrix plot: %s", exc)
        return None


def read_session_truth(cfg: EffectiveConfig, n_queries: int, n_refs: int, frames: int):
    """The ``evaluation.ground_truth`` file for a query of ``n_queries`` frames against ``n_refs``
    map places, cropped to the ``frames`` processed; None when none is given. A file made for
    other sizes is a FileFormatError naming it."""
    from slam.evaluation.ground_truth import read_place_truth

    path = cfg.session.evaluation.ground_truth
    return None if path is None else read_place_truth(path, n_queries, n_refs).crop(frames, n_refs)


def evaluate_session(query: str, query_ds, smap, cfg: EffectiveConfig, trace, frames: int,
                     plots: bool = True, truth=None) -> tuple[dict, SessionEvaluation]:
    """metrics.json's scores and what the plots need, from the loop's ``trace`` and the map;
    ``truth``: a place-truth file's ``PlaceTruth`` for the place metrics (``read_session_truth``)."""
    from slam.evaluation.reloc import evaluate_relocalization

    ev = SessionEvaluation()
    m: dict[str, Any] = {}
    ts = trace.timestamps
    ev.fused = trace.fused
    from slam.pipeline.adapters import per_frame_gt

    query_gt = per_frame_gt(query_ds, frames)
    st = trace.stats
    m["relocalizations"] = st["relocalizations"]
    m["tracking_losses"] = st["losses"]
    m["map_tracking_constraints"] = st["map_tracked"]
    m["verified_alternatives"] = st["verified_alternatives"]  # lost: next-best places that verified
    m["relocalizations_refused_by_dead_reckoning"] = st.get("refused_by_dead_reckoning", 0)
    m["events"] = st["events"][:50]
    if query_gt is not None and smap.T_gt_map is not None:
        ev.gt_map = inverse(smap.T_gt_map) @ query_gt
        fused_none, ok = _ate(ev.fused, ev.gt_map, ts, "none")
        fused_se3, _ = _ate(ev.fused, ev.gt_map, ts, "se3")
        m["ate_rmse_m"] = None if fused_none is None else fused_none.metrics.ate_rmse_m
        m["ate_align"] = "none (map frame; ground truth expressed in it with the map's T_gt_map)"
        m["ate_rmse_se3_m"] = None if fused_se3 is None else fused_se3.metrics.ate_rmse_m
        m["ate_coverage"] = float(ok.mean())
        ev.fused_err = np.linalg.norm(ev.fused[:, :3, 3] - ev.gt_map[:, :3, 3], axis=1)
        claimed = trace.claimed
        on = np.linalg.norm(trace.online[:, :3, 3] - ev.gt_map[:, :3, 3], axis=1)
        judged = claimed & np.isfinite(on)  # a claim without a pose or a frame without ground truth: no error
        m["ate_rmse_online_claimed_m"] = float(np.sqrt(np.mean(on[judged] ** 2))) if judged.any() else None
        rl = evaluate_relocalization(trace.online, claimed, ev.gt_map, *reloc_radii(cfg.session.evaluation.place_tolerance_m))
        m.update(rl.to_json())
    else:
        m.update({"ate_rmse_m": None, "reloc_recall": None, "reloc_precision": None, "time_to_first_reloc_frames": None,
                  "ate_note": "no ground truth for the query or the map: trajectory and relocalization not scored"})
    if query_gt is not None:
        odo, _ = _ate(trace.local, query_gt, ts, "se3")
        m["ate_rmse_odometry_only_m"] = None if odo is None else odo.metrics.ate_rmse_m
        m["odometry_align"] = "se3 to the query ground truth (the odometry chain has no map frame)"
        if odo is not None and ev.gt_map is not None:
            # the aligned chain, shown in the map frame for the plots
            ev.odo_aligned = inverse(smap.T_gt_map) @ odo.est_aligned.poses
            ev.odo_err = odo.ate_errors
    else:
        m["ate_rmse_odometry_only_m"] = None
    m.update(_place_eval(query, smap.reference, query_gt, smap, cfg, trace, frames, ev, truth))
    a, b = m.get("ate_rmse_m"), m.get("ate_rmse_odometry_only_m")
    if a is not None and b is not None:
        m["fused_vs_odometry_ate_ratio"] = a / b if b > 0 else None
        ev.checks.append((f"fused ATE {a:.2f} m <= 0.5 x odometry-only ATE {b:.2f} m", a <= 0.5 * b))
    if m.get("reloc_recall") is not None:
        ev.checks.append((f"reloc recall {m['reloc_recall']:.3f} >= 0.9", m["reloc_recall"] >= 0.9))
        ev.checks.append((f"reloc precision {m['reloc_precision']:.3f} >= 0.99", m["reloc_precision"] >= 0.99))
    if plots:
        ev.score_matrix = score_matrix(smap, trace)
    return m, ev
