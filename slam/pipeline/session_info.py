"""What a localization session reports beside its scores (metrics.json): the position input,
the session's scale, odometry health, the place-recognition recipe, the time per stage; and the
query's own GPS fixes when the session fuses them."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from slam.pipeline.settings import EffectiveConfig
from slam.pipeline.trace import LoopTrace

log = logging.getLogger(__name__)


def query_positions(cfg: EffectiveConfig, query_ds) -> tuple[np.ndarray | None, str]:
    """Absolute position input for gt/gps modes, and the label recorded in metrics.json."""
    from slam.positions import make_positions, parse_mode

    from loop_closure.registry import recognizer_info

    mode = cfg.slam.place_recognition.positions
    name, _ = parse_mode(mode)
    if not recognizer_info(cfg.slam.place_recognition.method).positions:
        return None, "none (the method uses no positions)"
    if name in ("gt", "gps"):
        pi = make_positions(mode, query_ds, seed=cfg.slam.training.seed + 1)
        label = "gt: the query's ground truth (an upper bound, not a localization result)" if name == "gt" else \
            f"{pi.label}: query ground truth + {pi.sigma:g} m noise"
        return pi.positions, label
    if name == "odometry":
        return None, "odometry: the session's own estimate (map frame when tracking, odometry chain when lost), relative windows"
    return None, "none"


def query_fixes(cfg: EffectiveConfig, map_dir: Path, query_ds, frames: int) -> dict:
    """The query's own GPS fixes by frame (of the first ``frames``) when the session fuses them
    (``session.tracking.query_gps``), else {}. Never on a map whose graph had no GPS factors: its
    frame is not the GPS's."""
    from slam.errors import ConfigError
    from slam.pipeline.adapters import gps_by_frame
    from slam.pipeline.stages import StageStore

    mode = cfg.session.tracking.query_gps
    if mode not in ("auto", "on", "off"):
        raise ConfigError(f"session.tracking.query_gps must be auto, on or off, got {mode!r}")
    from slam.odometry_run import scale_free

    o = cfg.slam.odometry
    if mode == "off" or (mode == "auto" and not (o.source == "gps" or scale_free(o.source, o.params))):
        return {}
    try:
        anchored = int(StageStore(map_dir).info("graph").get("gps", 0)) > 0  # the graph stage's record
    except (TypeError, ValueError):
        anchored = False
    if not anchored:
        log.warning("session.tracking.query_gps: the map's graph has no GPS factors, so the query's fixes are "
                    "not in its frame; not used")
        return {}
    return {k: f for k, f in gps_by_frame(query_ds).items() if k < frames}


def session_scale(cfg: EffectiveConfig, smap) -> tuple[EffectiveConfig, dict[str, Any]]:
    """``cfg`` with its metric gates derived from the map's measured scale (``scale.json``; measured
    now for a map built before it existed), and what metrics.json records of it."""
    from slam.pipeline.scale import map_scale, resolve_scale

    scale = map_scale(smap.dir, lambda: smap.open_reference(cfg), smap.poses)
    cfg, derived = resolve_scale(cfg, scale)
    if derived:
        log.info("session gates derived from scene depth %.3f m (%s): %s", scale.scene_depth_m, scale.depth_source, derived)
    return cfg, {**scale.to_json(), "derived": derived}


def odometry_health_metrics(trace: LoopTrace, map_dir: Path, source: str, query: str,
                            map_source: str | None = None) -> dict[str, Any]:
    """odometry_* (the query's steps) and map_odometry_* (the reference chain, built by
    ``map_source``, default ``source``) health keys; warns."""
    from slam.pipeline.odometry import OdometryChain
    from slam.pipeline.odometry_health import odometry_health, report_health

    h = odometry_health(trace.odometry_ok, trace.odometry_steps(), source)
    report_health(h, f"localization of {query}")
    out = h.to_metrics()
    chain_file = map_dir / "odometry.npz"
    if chain_file.exists():
        c = OdometryChain.load(chain_file)
        hm = odometry_health(c.ok, c.rel, map_source or source)  # warned about when the map was built
        out.update(hm.to_metrics("map_odometry_"))
    return out


def recipe_of(smap, cfg: EffectiveConfig) -> dict[str, Any]:
    """The whole place-recognition recipe that ran (issue 13): descriptor, its size, the
    recognizer's settings as fitted (and trained: place_model.json's record)."""
    from loop_closure.registry import recipe

    d = cfg.slam.descriptor
    return {"descriptor": d.name, "descriptor_params": dict(d.params), "descriptor_dim": int(smap.descriptors.shape[1]),
            "recognizer": recipe(smap.recognizer), "positions": cfg.slam.place_recognition.positions,
            "augmented_copies": smap.model_info.get("augmented_copies", 0), "train": smap.model_info.get("train", {})}


def stage_seconds(mres, t_map: float, trace: LoopTrace, loc_seconds: float, t_eval: float) -> dict[str, Any]:
    """Where the time went: map stages (built or loaded), the loop's parts per frame, evaluation."""
    per_frame = trace.stage_seconds
    other = loc_seconds - sum(v["seconds"] for v in per_frame.values())
    return {
        "session": {"map (build or load)": round(t_map, 3), "localize": round(loc_seconds, 3),
                    "evaluate": round(t_eval, 3)},
        "map": mres.stage_seconds,
        "localize": {**per_frame, "gating and bookkeeping": {"seconds": round(other, 3)}},
        # in threads beside the loop (the prefetch thread's reads, the recognizer run beside the
        # odometry): their time overlaps the loop's
        "localize, beside the loop": trace.overlapped_seconds,
    }
