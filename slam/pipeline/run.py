"""`slam run`: a localization session of a query traversal in the map of a reference traversal.

1. resolve the reference (``--map`` or the sequence's registered default) and open the query
2. build the map if missing (or resume it), load it
3. the per-frame loop: odometry, descriptor, place recognition, gating, iSAM2 (``localization.Localizer``)
4. evaluate (``results.evaluate_session``) and write every output (``results.write_session``)
"""

from __future__ import annotations

import logging
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from slam.datasets.registry import default_reference, resolve_spec
from slam.errors import ConfigError
from slam.fileio import atomic_write_json
from slam.pipeline.mapfile import load_session_map
from slam.pipeline.mapping import build_map, default_map_dir, open_dataset
from slam.pipeline.outputs import make_run_dir
from slam.pipeline.settings import EffectiveConfig
from slam.pipeline.viewer import ViewerOptions, record_session
from slam.pipeline.stages import ProgressFn

log = logging.getLogger(__name__)



@dataclass
class SessionResult:
    run_dir: Path
    query: str
    reference: str
    map_dir: Path
    metrics: dict[str, Any]
    files: dict[str, Path] = field(default_factory=dict)


def reference_for(query: str, map_ref: str | None) -> str:
    """The map's reference traversal: ``--map``, else the registered default of the query."""
    if map_ref:
        return map_ref
    ref = default_reference(query)
    if ref is not None:
        return ref
    if ":" in query:
        raise ConfigError(f"{query!r} is a LOADER:PATH traversal, which has no default map: give the reference "
                          "with --map (e.g. --map nordland:../shared/data/nordland/summer)")
    raise ConfigError(f"sequence {query!r} has no default reference map: give one with --map REF")


@dataclass
class LoopTrace:
    """Per-frame products of the loop: (M,) arrays / lists."""

    timestamps: np.ndarray
    online: np.ndarray  # (M, 4, 4) online map-frame pose, NaN while lost
    claimed: np.ndarray  # (M,) bool
    local: np.ndarray  # (M, 4, 4) odometry chain
    records: list
    sigma: np.ndarray  # (M,) marginal position sigma of the online pose (inf while lost)
    state: list  # (M,) (state, backend session) per frame
    seconds: float
    odometry_ok: np.ndarray  # (M,) bool: the source's own verdict on each step (frame 0: True)

    def odometry_steps(self) -> np.ndarray:
        """(M, 4, 4) T_{k-1}_k of the odometry chain (identity at frame 0)."""
        rel = np.empty_like(self.local)
        rel[0] = np.eye(4)
        rel[1:] = np.linalg.inv(self.local[:-1]) @ self.local[1:]
        return rel


def _query_positions(cfg: EffectiveConfig, query_ds) -> tuple[np.ndarray | None, str]:
    """Absolute position input for gt/gps modes, and the label recorded in metrics.json."""
    from slam.positions import make_positions, parse_mode

    mode = cfg.slam.place_recognition.positions
    name, _ = parse_mode(mode)
    if cfg.slam.place_recognition.method != "deepseqslam":
        return None, "none (the method uses no positions)"
    if name in ("gt", "gps"):
        pi = make_positions(mode, query_ds, seed=cfg.slam.training.seed + 1)
        label = "gt: the query's ground truth (an upper bound, not a localization result)" if name == "gt" else \
            f"{pi.label}: query ground truth + {pi.sigma:g} m noise"
        return pi.positions, label
    if name == "odometry":
        return None, "odometry: the session's own estimate (map frame when tracking, odometry chain when lost), relative windows"
    return None, "none"


@contextmanager
def loop_threads(n: int | None):
    """At most ``n`` BLAS / OpenMP / torch threads inside (None: leave them). The per-frame work is
    small matrix products, where extra threads mostly spin-wait (see SessionParams.loop_threads)."""
    if n is None:
        yield
        return
    from threadpoolctl import threadpool_limits

    torch = sys.modules.get("torch")  # only when something already uses it (DeepSeqSLAM)
    old = torch.get_num_threads() if torch is not None else None
    try:
        if torch is not None:
            torch.set_num_threads(int(n))
        with threadpool_limits(int(n)):
            yield
    finally:
        if torch is not None:
            torch.set_num_threads(old)


def localize(query_ds, smap, cfg: EffectiveConfig, descriptor, progress: ProgressFn | None, frames: int) -> tuple[LoopTrace, Any]:
    from slam.pipeline.adapters import place_image
    from slam.pipeline.localization import Localizer, State
    from slam.pipeline.odometry import OnlineOdometry
    from slam.pipeline.verify import Verifier

    pos_abs, _ = _query_positions(cfg, query_ds)
    ref_ds = None
    verifier = None
    if cfg.session.verify:
        verifier = Verifier.for_dataset(query_ds, cfg.session.verification)
        if verifier is not None:
            ref_ds = smap.open_reference(cfg)
    odo = OnlineOdometry(query_ds, cfg.slam.odometry.source, cfg.slam.odometry.params, frames)
    loc = Localizer(cfg, smap.poses, smap.recognizer, smap.axes, verifier,
                    (lambda r: ref_ds[int(r)]) if ref_ds is not None else None, pos_abs)
    ts = np.asarray(query_ds.timestamps[:frames], dtype=np.float64)
    online = np.full((frames, 4, 4), np.nan)
    claimed = np.zeros(frames, bool)
    sigma = np.full(frames, np.inf)
    state = []
    records = []
    odo_ok = np.ones(frames, bool)
    clock = loc.clock
    t0 = time.perf_counter()
    with loop_threads(cfg.session.loop_threads):
        for k in range(frames):
            with clock("dataset read / render"):
                frame = query_ds[k]
            with clock("odometry"):
                step = odo.step(frame)
            odo_ok[k] = k == 0 or step.ok
            loc.set_frame(frame)
            with clock("descriptor"):
                d = descriptor.compute(place_image(frame))
            out = loc.step(k, ts[k], None if k == 0 else step, d)
            if out.record is not None:
                records.append(out.record)
            if out.state is State.tracking and out.pose is not None:
                online[k] = out.pose
                claimed[k] = out.claimed
            sigma[k] = out.sigma_m
            state.append((out.state.value, out.session))
            if progress is not None:
                progress("localize", k + 1, frames, out.state.value)
    seconds = time.perf_counter() - t0
    trace = LoopTrace(ts, online, claimed, np.stack(loc.local), records, sigma, state, seconds, odo_ok)
    return trace, loc


def _session_scale(cfg: EffectiveConfig, smap) -> tuple[EffectiveConfig, dict[str, Any]]:
    """``cfg`` with its metric gates derived from the map's measured scale (``scale.json``; measured
    now for a map built before it existed), and what metrics.json records of it."""
    from slam.pipeline.scale import map_scale, resolve_scale

    scale = map_scale(smap.dir, lambda: smap.open_reference(cfg), smap.poses)
    cfg, derived = resolve_scale(cfg, scale)
    if derived:
        log.info("session gates derived from scene depth %.3f m (%s): %s", scale.scene_depth_m, scale.depth_source, derived)
    return cfg, {**scale.to_json(), "derived": derived}


def _odometry_health(trace: LoopTrace, map_dir: Path, source: str, query: str) -> dict[str, Any]:
    """odometry_* (the query's steps) and map_odometry_* (the reference chain) health keys; warns."""
    from slam.pipeline.odometry import OdometryChain
    from slam.pipeline.odometry_health import odometry_health, report_health

    h = odometry_health(trace.odometry_ok, trace.odometry_steps(), source)
    report_health(h, f"localization of {query}")
    out = h.to_metrics()
    chain_file = map_dir / "odometry.npz"
    if chain_file.exists():
        c = OdometryChain.load(chain_file)
        hm = odometry_health(c.ok, c.rel, source)  # warned about when the map was built
        out.update(hm.to_metrics("map_odometry_"))
    return out


def _recipe(smap, cfg: EffectiveConfig) -> dict[str, Any]:
    """The whole place-recognition recipe that ran (issue 13): descriptor, its size, the
    recognizer's settings as fitted (and trained: place_model.json's record)."""
    from loop_closure.registry import recipe

    d = cfg.slam.descriptor
    return {"descriptor": d.name, "descriptor_params": dict(d.params), "descriptor_dim": int(smap.descriptors.shape[1]),
            "recognizer": recipe(smap.recognizer), "positions": cfg.slam.place_recognition.positions,
            "augmented_copies": smap.model_info.get("augmented_copies", 0), "train": smap.model_info.get("train", {})}


def _stage_seconds(mres, t_map: float, loc, loc_seconds: float, t_eval: float) -> dict[str, Any]:
    """Where the time went: map stages (built or loaded), the loop's parts per frame, evaluation."""
    per_frame = loc.clock.to_json()
    other = loc_seconds - sum(v["seconds"] for v in per_frame.values())
    return {
        "session": {"map (build or load)": round(t_map, 3), "localize": round(loc_seconds, 3),
                    "evaluate": round(t_eval, 3)},
        "map": mres.stage_seconds,
        "localize": {**per_frame, "gating and bookkeeping": {"seconds": round(other, 3)}},
    }


def run_session(query: str, map_ref: str | None, cfg: EffectiveConfig, output: Path | None = None,
                data_root: Path | None = None, progress: ProgressFn | None = None,
                viewer: ViewerOptions | None = None) -> SessionResult:
    from slam.pipeline.recognition import make_descriptor
    from slam.pipeline.outputs import write_session
    from slam.pipeline.results import evaluate_session

    t_start = time.perf_counter()
    # 1. which map, and the query (opened first: a missing query is reported before any mapping)
    reference = reference_for(query, map_ref)
    resolve_spec(reference, data_root)  # an unknown reference name fails here, before mapping
    query_ds = open_dataset(query, data_root, cfg)
    # 2. the map (built or resumed)
    map_dir = default_map_dir(cfg, reference)
    mres = build_map(reference, cfg, map_dir, data_root, progress)
    smap = load_session_map(map_dir, cfg)
    cfg, scale_info = _session_scale(cfg, smap)
    t_map = time.perf_counter() - t_start
    # 3. descriptors of the query (cached), then the loop
    frames = len(query_ds) if cfg.session.max_frames is None else min(len(query_ds), cfg.session.max_frames)
    if frames < 2:
        raise ConfigError(f"{query}: a localization session needs at least 2 frames, got {frames}")
    dc = cfg.slam.descriptor
    desc = make_descriptor(dc.name, dc.params)
    t_loc0 = time.perf_counter()
    trace, loc = localize(query_ds, smap, cfg, desc, progress, frames)
    loc_seconds = time.perf_counter() - t_loc0
    # 4. results
    run_dir = make_run_dir(cfg.slam.output.root, query, output)
    cfg.save(run_dir / "config.yaml")
    _, pos_label = _query_positions(cfg, query_ds)
    t_eval = time.perf_counter()
    metrics, ev = evaluate_session(query, query_ds, smap, cfg, trace, loc, frames)
    t_eval = time.perf_counter() - t_eval
    metrics.update(_odometry_health(trace, map_dir, cfg.slam.odometry.source, query))
    metrics["session_scale"] = scale_info
    metrics.update({
        "frames": frames,
        "seconds": round(loc_seconds, 3),
        "fps": round(frames / max(loc_seconds, 1e-9), 3),
        "map_seconds": round(t_map, 3),
        "map_stages_run": mres.stages_run,
        "total_seconds": round(time.perf_counter() - t_start, 3),
        "position_input": pos_label,
        "odometry": cfg.slam.odometry.source,
        "place_recognition": cfg.slam.place_recognition.method,
        "descriptor": cfg.slam.descriptor.name,
        "ds": int(getattr(smap.recognizer, "ds", cfg.slam.place_recognition.ds)),
        "recipe": _recipe(smap, cfg),
        "query": query,
        "reference": reference,
        "map_dir": str(map_dir.resolve()),
    })
    metrics["stage_seconds"] = _stage_seconds(mres, t_map, loc, loc_seconds, t_eval)
    t_write = time.perf_counter()
    files = write_session(run_dir, query, reference, query_ds, smap, cfg, trace, loc, ev, metrics)
    # the outputs' own time is known only after they are written: metrics.json gets it too
    metrics["stage_seconds"]["session"]["write outputs"] = round(time.perf_counter() - t_write, 3)
    metrics["total_seconds"] = round(time.perf_counter() - t_start, 3)
    atomic_write_json(run_dir / "metrics.json", metrics)
    if viewer is not None and viewer.enabled:  # the rerun recording (slam.pipeline.viewer)
        rrd = record_session(viewer, query_ds, smap, trace, ev, f"{query} in {reference}")
        if rrd is not None:
            files["rerun"] = rrd
    return SessionResult(run_dir, query, reference, map_dir, metrics, files)
