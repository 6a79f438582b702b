"""The session's scale, measured from the data: every metric gate follows from it.

A gate in metres that suits a car (2 m of agreement between matches, 6 m around the prediction)
is wrong in a kitchen, and one that suits a kitchen is wrong on a railway. So the metric session
settings default to ``None`` and are derived here from what the reference traversal measures:

- ``scene_depth_m``: the median distance to what the camera sees (median over sampled frames of
  the median valid depth: depth image, else LiDAR ranges, else stereo-triangulated corners).
  Two views show the same place when they are close compared with this depth, so place-level
  quantities (tolerance, gates, claim sigma, place-constraint sigma) scale with it.
- ``place_spacing_m``: the median distance between consecutive reference frames (odometry chain).
  Without any depth (mono, uncalibrated images) the scene depth is taken as
  ``DEPTH_PER_SPACING`` x the spacing (the town's measured ratio).

``FACTORS`` holds each derived setting as a multiple of the scene depth. They are the values the
generated town (median scene depth 8.23 m) was tuned at, divided by that depth: the town keeps its
settings (to rounding), and a new dataset gets the same recipe in its own units. Explicit values
(config file, preset) always win; ``metrics.json`` records the scale and every derived value.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from slam.fileio import atomic_write_json
from slam.pipeline.settings import EffectiveConfig, extend_bound, set_fields

log = logging.getLogger(__name__)

SCALE_FILE = "scale.json"
DEPTH_SAMPLES = 16  # frames sampled along the reference for the depth statistic
# The generated town at 4 Hz: median scene depth 8.23 m over a median frame spacing of 2.76 m.
DEPTH_PER_SPACING = 3.0
# session.<field> (or backend.<field>) = factor x scene depth. The town's tuned value / 8.23 m.
FACTORS: dict[str, float] = {
    "session.relocalization.consistency_m": 0.25,  # 2 m: rms of agreeing matches after the rigid fit
    "session.tracking.gate_m": 0.75,  # 6 m: a match this far from the prediction is not the same place
    "session.tracking.claim_sigma_m": 0.5,  # 4 m: position sigma up to which the system claims a pose
    "session.verification.max_offset_m": 0.6,  # 5 m: a verified pose farther from its view is implausible
    "session.evaluation.place_tolerance_m": 0.6,  # 5 m: a place match is correct within this (evaluation)
    "session.relocalization.anchor_prior_trans_sigma_m": 1.2,  # 10 m: weak prior at the anchoring frame
    "session.loss.above_sigma_m": 6.0,  # 50 m: position sigma above which the session is lost
    "session.loss.after_distance_m": 25.0,  # 200 m: travelled without an accepted constraint
    "session.verification.sigma_m": 0.06,  # 0.5 m: translation sigma of a verified relative pose
    "backend.place_position_sigma_m": 0.6,  # 5 m: position sigma of an appearance-only match
    # travel between two appearance-only constraints (their errors are one offset between views
    # until the camera has moved about this far); 2 m in the town, below its 2.7 m frame spacing
    "session.tracking.appearance_spacing_m": 0.25,
}
# Derived only from a measured depth; 0 (every match) when the depth is a guess from the spacing:
# on Nordland (no depth) 0.25 x the guessed 720 m skipped matches of the slow stretches, which
# are 240 m apart and independent, and reloc recall at 5 m fell from 0.487 to 0.457.
NEEDS_MEASURED_DEPTH = frozenset({"session.tracking.appearance_spacing_m"})
NO_DEPTH = "place spacing (no depth sensor)"
# A verified pose turned further from its reference view than the platform turns over the offset
# gate's travel (SceneScale.turn_deg) is implausible; without a measured chain: a car's 15 deg.
ANGLE_KEY = "session.verification.max_angle_deg"
FALLBACK_MAX_ANGLE_DEG = 15.0
# A failed odometry step is the source's constant-velocity guess. How wrong a run of such guesses
# gets is a fact of the vehicle's motion: measured on the reference by replaying the guess over
# every stretch of GAP_STEPS good steps (the trackers guess for at most 10 frames), the
# GAP_QUANTILE-th percentile of the accumulated error after n guesses. A percentile, not the rms:
# the error is ~0 on straights and grows with n^2 in turns (one bias, not independent noise), and
# the claim gate needs the bound that holds in the turns.
GAP_STEPS = 10
GAP_QUANTILE = 95.0


@dataclass(frozen=True)
class SceneScale:
    """What the reference traversal measures (metres)."""

    scene_depth_m: float
    place_spacing_m: float
    depth_source: str  # depth image | lidar | stereo | place spacing (no depth sensor)
    # (GAP_STEPS,) accumulated error of n = 1..GAP_STEPS constant-velocity guesses (rad, m)
    gap_rot_rad: tuple[float, ...] = ()
    gap_trans_m: tuple[float, ...] = ()
    # GAP_QUANTILE-th percentile of the heading change over a travel of the verification offset
    # gate (deg): how differently this platform can face at two views that close (turn_over_travel)
    turn_deg: float | None = None

    @property
    def measured_depth(self) -> bool:
        """False when the depth is the DEPTH_PER_SPACING guess (no depth sensor)."""
        return self.depth_source in ("depth image", "lidar", "stereo")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def place_spacing(poses: np.ndarray) -> float:
    """Median distance [m] between consecutive (N, 4, 4) poses (moving steps only)."""
    d = np.linalg.norm(np.diff(np.asarray(poses)[:, :3, 3], axis=0), axis=1)
    d = d[np.isfinite(d) & (d > 1e-9)]
    return float(np.median(d)) if len(d) else float("nan")


def constant_velocity_errors(poses: np.ndarray, ok: np.ndarray | None = None, steps: int = GAP_STEPS,
                             q: float = GAP_QUANTILE) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(steps,) rotation [rad] and translation [m] errors, the q-th percentile over the traversal,
    of predicting n = 1..steps steps of the (N, 4, 4) chain by repeating the step before them;
    only stretches whose steps are all good (``ok`` (N,) bool, the source's verdicts) count."""
    from scipy.spatial.transform import Rotation

    P = np.asarray(poses, np.float64)
    rel = np.linalg.inv(P[:-1]) @ P[1:]  # rel[i] = T_i_(i+1)
    good = np.ones(len(rel), bool) if ok is None else np.asarray(ok, bool)[1:]
    err_r, err_t = [[] for _ in range(steps)], [[] for _ in range(steps)]
    for k in range(len(rel) - 1):
        if not good[k]:
            continue
        v, G, A = rel[k], np.eye(4), np.eye(4)
        for n in range(steps):
            j = k + 1 + n
            if j >= len(rel) or not good[j]:
                break
            G, A = G @ v, A @ rel[j]
            E = np.linalg.solve(A, G)
            err_r[n].append(E[:3, :3])  # one batched Rotation per n below (per matrix: ~2 s a map)
            err_t[n].append(float(np.linalg.norm(E[:3, 3])))
    if not err_r[0]:
        return (), ()
    err_r = [Rotation.from_matrix(np.stack(r)).magnitude() if r else [] for r in err_r]
    out_r, out_t = [], []
    for n in range(steps):  # a stretch too short for n guesses: the last measured growth goes on
        if len(err_r[n]):
            out_r.append(float(np.percentile(err_r[n], q)))
            out_t.append(float(np.percentile(err_t[n], q)))
        else:
            out_r, out_t = extend_bound(out_r, n + 1), extend_bound(out_t, n + 1)
    # accumulated errors only grow (a percentile per n need not)
    return tuple(np.maximum.accumulate(out_r).round(6).tolist()), tuple(np.maximum.accumulate(out_t).round(6).tolist())


def turn_over_travel(poses: np.ndarray, travel_m: float, ok: np.ndarray | None = None,
                     q: float = GAP_QUANTILE) -> float | None:
    """The q-th percentile [deg] of the rotation between each pose of the (N, 4, 4) chain and the
    first later one at least ``travel_m`` further along it, over stretches of good steps only
    (``ok`` (N,): the source's verdicts; a guessed step's turn is no measurement). None: no such
    stretch travels that far. A car turns ~25 deg in 5 m at the 95th percentile; a handheld camera
    35-60 deg in a metre."""
    from scipy.spatial.transform import Rotation

    P = np.asarray(poses, np.float64)
    if len(P) < 2 or not travel_m > 0 or not np.isfinite(P).all():
        return None
    good = np.ones(len(P), bool) if ok is None else np.asarray(ok, bool).copy()
    good[0] = True
    bad_before = np.cumsum(~good)  # failed steps up to each pose
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1))])
    j = np.searchsorted(s, s + travel_m)
    i = np.nonzero(j < len(P))[0]
    i = i[bad_before[j[i]] == bad_before[i]]  # no failed step within (i, j]
    if not len(i):
        return None
    R = np.einsum("nji,njk->nik", P[i, :3, :3], P[j[i], :3, :3])  # R_i^T R_j
    return float(np.degrees(np.percentile(Rotation.from_matrix(R).magnitude(), q)))


def _frame_depth(frame, rig) -> tuple[float | None, str]:
    """Median valid depth of one frame and where it came from (None: this frame has no depth)."""
    depth = frame.images.get("depth")
    if depth is not None:
        d = np.asarray(depth)
        d = d.astype(np.float64) if d.dtype.kind == "f" else d.astype(np.float64) / float(getattr(rig, "depth_scale", 1000.0))
        d = d[np.isfinite(d) & (d > 0)]
        if len(d):
            return float(np.median(d)), "depth image"
    if frame.points is not None and len(frame.points):
        r = np.linalg.norm(np.asarray(frame.points, np.float64), axis=1)
        r = r[np.isfinite(r) & (r > 0)]
        if len(r):
            return float(np.median(r)), "lidar"
    if rig is not None and getattr(rig, "right", None) is not None and "left" in frame.images and "right" in frame.images:
        from frontend.features import FeatureParams, detect_corners, stereo_disparity, to_grey

        left, right = to_grey(frame.images["left"]), to_grey(frame.images["right"])
        p = FeatureParams()
        pts = detect_corners(left, p)
        d, ok = stereo_disparity(left, right, pts, p)
        if ok.sum() >= 10:
            z = rig.left.K[0, 0] * rig.baseline / d[ok]
            return float(np.median(z)), "stereo"
    return None, ""


def measure_scale(dataset, chain_poses: np.ndarray, ok: np.ndarray | None = None) -> SceneScale:
    """Scene depth from DEPTH_SAMPLES frames of ``dataset``; the spacing and the constant-velocity
    gap errors of its (N, 4, 4) chain (``ok``: (N,) the source's verdict per step)."""
    spacing = place_spacing(chain_poses)
    gap_r, gap_t = constant_velocity_errors(chain_poses, ok)
    rig = getattr(dataset, "rig", None)
    depths, source = [], ""
    for i in np.unique(np.linspace(0, len(dataset) - 1, DEPTH_SAMPLES).astype(int)):
        z, src = _frame_depth(dataset[int(i)], rig)
        if z is not None:
            depths.append(z)
            source = src
    if depths:
        depth = float(np.median(depths))
    elif not np.isfinite(spacing):
        raise ValueError("the reference neither measures depth nor moves: no scale to derive the gates from")
    else:
        depth, source = DEPTH_PER_SPACING * spacing, NO_DEPTH
    turn = turn_over_travel(chain_poses, FACTORS["session.verification.max_offset_m"] * depth, ok)
    return SceneScale(depth, spacing, source, gap_r, gap_t, None if turn is None else round(turn, 3))


def save_scale(map_dir: Path, scale: SceneScale) -> None:
    atomic_write_json(Path(map_dir) / SCALE_FILE, scale.to_json())


def load_scale(map_dir: Path) -> SceneScale | None:
    path = Path(map_dir) / SCALE_FILE
    if not path.exists():
        return None
    try:
        raw = json.loads(path.read_text())
        sc = SceneScale(**{**raw, "gap_rot_rad": tuple(raw.get("gap_rot_rad", ())),
                           "gap_trans_m": tuple(raw.get("gap_trans_m", ()))})
    except (ValueError, TypeError) as exc:
        log.warning("%s unreadable (%s): measuring the scale again", path, exc)
        return None
    if "gap_rot_rad" not in raw or "turn_deg" not in raw:
        return None  # written before the gap errors / the turn were measured
    return sc


def _setting(cfg: EffectiveConfig, key: str) -> Any:
    """The value of a FACTORS key (``session.<group>.x`` or ``backend.x``) in ``cfg``."""
    from slam.pipeline.stages import read_field

    return read_field(cfg, key if key.startswith("session.") else f"slam.{key}")


def unresolved(cfg: EffectiveConfig) -> list[str]:
    """The FACTORS settings still ``None`` in ``cfg`` (no scale applied yet)."""
    return [k for k in (*FACTORS, ANGLE_KEY) if _setting(cfg, k) is None]


def resolve_from_spacing(cfg: EffectiveConfig, map_poses: np.ndarray) -> EffectiveConfig:
    """``cfg`` with what is still unresolved derived from the map's own place spacing (as for a
    reference without a depth sensor): for a Localizer given no measured scale."""
    if not unresolved(cfg):
        return cfg
    sp = place_spacing(np.asarray(map_poses, dtype=np.float64))
    cfg, derived = resolve_scale(cfg, SceneScale(DEPTH_PER_SPACING * sp, sp, NO_DEPTH))
    log.info("session gates from the map's place spacing %.3f m: %s", sp, derived)
    return cfg


def map_scale(map_dir: Path, dataset_fn, poses: np.ndarray, remeasure: bool = False,
              ok: np.ndarray | None = None) -> SceneScale:
    """The scale kept in ``map_dir`` (``scale.json``), measured from ``dataset_fn()`` and the
    (N, 4, 4) ``poses`` (``ok``: their steps' verdicts) and saved when it is missing or ``remeasure``."""
    sc = None if remeasure else load_scale(map_dir)
    if sc is None:
        sc = measure_scale(dataset_fn(), poses, ok)
        save_scale(map_dir, sc)
        log.info("%s: scene depth %.3f m (%s), frame spacing %.3f m", map_dir, sc.scene_depth_m, sc.depth_source,
                 sc.place_spacing_m)
    return sc


def resolve_scale(cfg: EffectiveConfig, scale: SceneScale) -> tuple[EffectiveConfig, dict[str, Any]]:
    """``cfg`` with every ``None`` metric setting of ``FACTORS`` derived from ``scale`` (and the
    failed-step growth from its gap errors), and those values."""
    guessed = not scale.measured_depth
    derived = {k: 0.0 if guessed and k in NEEDS_MEASURED_DEPTH else round(FACTORS[k] * scale.scene_depth_m, 4)
               for k in unresolved(cfg) if k in FACTORS}
    loss = cfg.session.loss
    if loss.fallback_gap_rot_rad is None and scale.gap_rot_rad:
        derived["session.loss.fallback_gap_rot_rad"] = [round(x, 6) for x in scale.gap_rot_rad]
    if loss.fallback_gap_trans_m is None and scale.gap_trans_m:
        derived["session.loss.fallback_gap_trans_m"] = [round(x, 6) for x in scale.gap_trans_m]
    if cfg.session.verification.max_angle_deg is None:
        derived[ANGLE_KEY] = scale.turn_deg if scale.turn_deg is not None else FALLBACK_MAX_ANGLE_DEG
    out = set_fields(cfg, derived)
    return out, derived
