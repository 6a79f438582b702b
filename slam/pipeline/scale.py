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
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from slam.fileio import atomic_write_json
from slam.pipeline.settings import EffectiveConfig

log = logging.getLogger(__name__)

SCALE_FILE = "scale.json"
DEPTH_SAMPLES = 16  # frames sampled along the reference for the depth statistic
# The generated town at 4 Hz: median scene depth 8.23 m over a median frame spacing of 2.76 m.
DEPTH_PER_SPACING = 3.0
# session.<field> (or backend.<field>) = factor x scene depth. The town's tuned value / 8.23 m.
FACTORS: dict[str, float] = {
    "session.consistency_m": 0.25,  # 2 m: rms of agreeing matches after the rigid fit
    "session.gate_m": 0.75,  # 6 m: a match this far from the prediction is not the same place
    "session.claim_sigma_m": 0.5,  # 4 m: position sigma up to which the system claims a pose
    "session.verify_max_offset_m": 0.6,  # 5 m: a verified pose farther from its view is implausible
    "session.place_tolerance_m": 0.6,  # 5 m: a place match is correct within this (evaluation)
    "session.anchor_prior_trans_sigma_m": 1.2,  # 10 m: weak prior at the anchoring frame
    "session.lost_above_sigma_m": 6.0,  # 50 m: position sigma above which the session is lost
    "session.lost_after_distance_m": 25.0,  # 200 m: travelled without an accepted constraint
    "session.verified_sigma_m": 0.06,  # 0.5 m: translation sigma of a verified relative pose
    "backend.place_position_sigma_m": 0.6,  # 5 m: position sigma of an appearance-only match
    # travel between two appearance-only constraints (their errors are one offset between views
    # until the camera has moved about this far); 2 m in the town, below its 2.7 m frame spacing
    "session.appearance_spacing_m": 0.25,
}
# Derived only from a measured depth; 0 (every match) when the depth is a guess from the spacing:
# on Nordland (no depth) 0.25 x the guessed 720 m skipped matches of the slow stretches, which
# are 240 m apart and independent, and reloc recall at 5 m fell from 0.487 to 0.457.
NEEDS_MEASURED_DEPTH = frozenset({"session.appearance_spacing_m"})
NO_DEPTH = "place spacing (no depth sensor)"


@dataclass(frozen=True)
class SceneScale:
    """What the reference traversal measures (metres)."""

    scene_depth_m: float
    place_spacing_m: float
    depth_source: str  # depth image | lidar | stereo | place spacing (no depth sensor)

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


def measure_scale(dataset, chain_poses: np.ndarray) -> SceneScale:
    """Scene depth from DEPTH_SAMPLES frames of ``dataset`` and the spacing of its (N, 4, 4) chain."""
    spacing = place_spacing(chain_poses)
    rig = getattr(dataset, "rig", None)
    depths, source = [], ""
    for i in np.unique(np.linspace(0, len(dataset) - 1, DEPTH_SAMPLES).astype(int)):
        z, src = _frame_depth(dataset[int(i)], rig)
        if z is not None:
            depths.append(z)
            source = src
    if depths:
        return SceneScale(float(np.median(depths)), spacing, source)
    if not np.isfinite(spacing):
        raise ValueError("the reference neither measures depth nor moves: no scale to derive the gates from")
    return SceneScale(DEPTH_PER_SPACING * spacing, spacing, NO_DEPTH)


def save_scale(map_dir: Path, scale: SceneScale) -> None:
    atomic_write_json(Path(map_dir) / SCALE_FILE, scale.to_json())


def load_scale(map_dir: Path) -> SceneScale | None:
    path = Path(map_dir) / SCALE_FILE
    if not path.exists():
        return None
    try:
        return SceneScale(**json.loads(path.read_text()))
    except (ValueError, TypeError) as exc:
        log.warning("%s unreadable (%s): measuring the scale again", path, exc)
        return None


def _setting(cfg: EffectiveConfig, key: str) -> Any:
    """The value of a FACTORS key (``session.x`` or ``backend.x``) in ``cfg``."""
    section, name = key.split(".")
    return getattr(cfg.session if section == "session" else cfg.slam.backend, name)


def unresolved(cfg: EffectiveConfig) -> list[str]:
    """The FACTORS settings still ``None`` in ``cfg`` (no scale applied yet)."""
    return [k for k in FACTORS if _setting(cfg, k) is None]


def map_scale(map_dir: Path, dataset_fn, poses: np.ndarray, remeasure: bool = False) -> SceneScale:
    """The scale kept in ``map_dir`` (``scale.json``), measured from ``dataset_fn()`` and the
    (N, 4, 4) ``poses`` and saved when it is missing or ``remeasure``."""
    sc = None if remeasure else load_scale(map_dir)
    if sc is None:
        sc = measure_scale(dataset_fn(), poses)
        save_scale(map_dir, sc)
        log.info("%s: scene depth %.3f m (%s), frame spacing %.3f m", map_dir, sc.scene_depth_m, sc.depth_source,
                 sc.place_spacing_m)
    return sc


def resolve_scale(cfg: EffectiveConfig, scale: SceneScale) -> tuple[EffectiveConfig, dict[str, float]]:
    """``cfg`` with every ``None`` metric setting of ``FACTORS`` derived from ``scale``, and those values."""
    guessed = not scale.measured_depth
    derived = {k: 0.0 if guessed and k in NEEDS_MEASURED_DEPTH else round(FACTORS[k] * scale.scene_depth_m, 4)
               for k in unresolved(cfg)}
    session = {k.split(".")[1]: v for k, v in derived.items() if k.startswith("session.")}
    backend = {k.split(".")[1]: v for k, v in derived.items() if k.startswith("backend.")}
    out = EffectiveConfig(replace(cfg.slam, backend=replace(cfg.slam.backend, **backend)), replace(cfg.session, **session))
    return out, derived
