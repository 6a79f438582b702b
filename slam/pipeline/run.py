"""`slam run`: a localization session of a query traversal in the map of a reference traversal.

``Session.run()`` is the story: open (the reference and the query) -> map (build or load it, and
the session's gates from its measured scale) -> localize (``localization.SessionLoop``, one
``step(frame)`` per frame) -> evaluate (``results.evaluate_session``, a function of the trace) ->
write (``outputs.write_session``; metrics.json last, once).
"""

from __future__ import annotations

import logging
import sys
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from backend.errors import BackendError
from slam.datasets.registry import default_reference, resolve_spec
from slam.errors import ConfigError, SessionStoppedError
from slam.fileio import atomic_write_json
from slam.pipeline.mapfile import load_session_map
from slam.pipeline.mapping import build_map, default_map_dir, map_config, open_dataset
from slam.pipeline.outputs import make_run_dir
from slam.pipeline.results import read_session_truth
from slam.pipeline.settings import EffectiveConfig
from slam.pipeline.viewer import SessionRecorder, ViewerOptions
from slam.pipeline.stages import ProgressFn
from slam.pipeline.session_info import (odometry_health_metrics, query_fixes, query_positions, recipe_of,
                                        session_scale, stage_seconds)
from slam.pipeline.trace import LoopTrace

log = logging.getLogger(__name__)


@dataclass
class SessionResult:
    run_dir: Path
    query: str
    reference: str
    map_dir: Path
    metrics: dict[str, Any]
    files: dict[str, Path] = field(default_factory=dict)


# trace.stopped["error"] of a session stopped by Ctrl-C (its frames so far are still written)
INTERRUPTED = "interrupted (Ctrl-C)"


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


# frames the odometry may run ahead of the localizer (session.parallel_localizer). Verifications
# come in bursts (a stretch of unmatched frames each verified against the map, ~110 ms apiece):
# 16 frames ride over them. Warm default session, paired runs, one after the other: 2 frames
# 53.4 / 51.6 s (the loop waited 6.9 / 6.7 s for the localizer), 16 frames 45.9 / 47.0 s
# (1.7 / 1.8 s), 48 frames 45.8 s; identical metrics (the decisions are in frame order either way).
# With the live viewer on, its outcomes stay within PIPELINE_FRAMES_LIVE frames of the odometry.
PIPELINE_FRAMES = 16
PIPELINE_FRAMES_LIVE = 2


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


def localize(query_ds, smap, cfg: EffectiveConfig, descriptor, progress: ProgressFn | None, frames: int,
             watch=None, positions_abs=None) -> LoopTrace:
    """The per-frame loop over the first ``frames`` query frames (``localization.SessionLoop``);
    ``watch(k, frame, outcome)`` is told each frame's outcome (the live viewer); ``positions_abs``:
    the recognizer's absolute position input (``session_info.query_positions``), or None."""
    from slam.pipeline.adapters import place_image
    from slam.pipeline.localization import Localizer, SessionLoop
    from slam.pipeline.odometry import OnlineOdometry
    from slam.pipeline.prefetch import Prefetch
    from slam.pipeline.verify import Verifier

    ref_frame = verifier = ref_store = None
    v = cfg.session.verification
    if v.enabled:
        from slam.odometry_run import MONOCULAR_SOURCES
        from slam.pipeline.verify import MapStructure, ReferenceFeatures

        # a monocular session's sensor is its one camera: no depth image of the query in the
        # verification. A map built by one camera has no depth either: its reference frames carry
        # the map's own structure instead (two map keyframes, their map poses). A map surveyed with
        # depth (session.mapping.odometry stereo, rgbd, ...) gives a monocular query metric PnP.
        mono = cfg.slam.odometry.source in MONOCULAR_SOURCES
        map_mono = map_config(cfg).slam.odometry.source in MONOCULAR_SOURCES
        verifier = Verifier.for_dataset(query_ds, v.params, not mono, reference_depth=not map_mono)
        if verifier is not None:
            ref_ds = smap.open_reference(cfg)
            # what verification reads of a reference frame: its place image, and its depth
            # unless the map's own structure stands in for it (a monocular map)
            want = tuple(s for s in ref_ds.sensors if s in ("left", "rgb") or (s == "depth" and not map_mono))
            ref_frame = lambda r: ref_ds.read(int(r), want or None)  # noqa: E731
            if map_mono:
                ref_frame = MapStructure(ref_frame, smap.poses, query_ds.rig, v.params,
                                         cfg.session.relocalization.consistency_m).frame
            kept = ReferenceFeatures.file_for(smap.dir, verifier, "map structure" if map_mono else "sensor depth",
                                              smap.descriptors, *([smap.poses] if map_mono else []))
            ref_store = ReferenceFeatures(ref_frame, verifier, kept, ref_ds.timestamps)
            ref_frame = ref_store.frame
    odo = OnlineOdometry(query_ds, cfg.slam.odometry.source, cfg.slam.odometry.params, frames)
    loc = Localizer(cfg, smap.poses, smap.recognizer, smap.axes, verifier, ref_frame, positions_abs,
                    query_fixes(cfg, smap.dir, query_ds, frames), smap.pose_covariances)
    loop = SessionLoop(loc, odo, descriptor, place_image, frames, cfg.session.parallel_recognizer,
                       cfg.session.parallel_localizer)
    pending: deque = deque()  # (k, frame, future outcome), oldest first

    def finish(keep: int) -> bool:
        """Take the outcomes of the oldest frames until ``keep`` are in flight; False: stopped."""
        while len(pending) > keep:
            k, frame, fut = pending.popleft()
            try:
                with loop.clock("waiting for the localizer"):
                    out = fut.result()
            except BackendError as exc:  # the graph cannot go on: keep the frames before, report
                loop.stopped = {"frame": k, "error": str(exc)}
                log.error("frame %d: the session stops (%s); the %d frames before are evaluated", k, exc, k)
                return False
            if watch is not None:
                with loop.clock("viewer"):
                    watch(k, frame, out)
            if progress is not None:
                progress("localize", k + 1, frames, out.state.value)
        return True

    try:
        with loop_threads(cfg.session.loop_threads), Prefetch(query_ds, frames, cfg.session.prefetch_frames) as ahead:
            try:
                reader = iter(ahead)
                for k in range(frames):
                    try:
                        with loop.clock("dataset read / render"):  # waiting for the prefetch thread
                            frame = next(reader)
                        pending.append((k, frame, loop.submit(frame)))
                    except Exception as exc:
                        # the frames still in flight come first: a stop there is the session's
                        # end, and this frame (read or odometry ahead of it) was never reached
                        if not finish(0):
                            log.debug("frame %d (read ahead of the stop): %s", k, exc)
                            break
                        raise
                    if not finish(PIPELINE_FRAMES if watch is None else PIPELINE_FRAMES_LIVE):
                        break
                else:
                    finish(0)
            except KeyboardInterrupt:
                # Ctrl-C: the frames already submitted are finished (a second Ctrl-C aborts), then
                # evaluated and written as a stopped session; Session.write re-raises the interrupt
                log.warning("interrupted: finishing the frames in flight, then writing the frames so far")
                if finish(0):
                    loop.stopped = {"frame": loop.k, "error": INTERRUPTED}
            finally:
                loop.close()  # no work left in flight beyond the thread limits
    finally:
        if ref_store is not None:
            ref_store.save()  # also after an error: the features extracted so far are kept
    trace = loop.trace()
    trace.overlapped_seconds = {**ahead.timing(), **trace.overlapped_seconds}
    return trace


class Session:
    """One ``slam run``: a query traversal localized in the map of its reference."""

    def __init__(self, query: str, map_ref: str | None, cfg: EffectiveConfig, output: Path | None = None,
                 data_root: Path | None = None, progress: ProgressFn | None = None,
                 viewer: ViewerOptions | None = None) -> None:
        self.query, self.map_ref, self.cfg, self.output = query, map_ref, cfg, output
        self.data_root, self.progress, self.viewer = data_root, progress, viewer
        self.t_start = time.perf_counter()
        self.seconds: dict[str, float] = {}

    def run(self) -> SessionResult:
        self.open()
        self.map()
        trace = self.localize()
        metrics, ev = self.evaluate(trace)
        return self.write(trace, metrics, ev)

    def open(self) -> None:
        """Which map, and the query (opened first: a missing query is reported before any mapping)."""
        self.reference = reference_for(self.query, self.map_ref)
        resolve_spec(self.reference, self.data_root)  # an unknown reference name fails here, before mapping
        self.query_ds = open_dataset(self.query, self.data_root, self.cfg)
        n, cap = len(self.query_ds), self.cfg.session.max_frames
        self.frames = n if cap is None else min(n, cap)
        if self.frames < 2:
            raise ConfigError(f"{self.query}: a localization session needs at least 2 frames, got {self.frames}")

    def map(self) -> None:
        """Build (or resume) the map, load it, and derive the session's gates from its scale."""
        self.map_dir = default_map_dir(self.cfg, self.reference)
        self.mres = build_map(self.reference, self.cfg, self.map_dir, self.data_root, self.progress)
        self.smap = load_session_map(self.map_dir, self.cfg)
        self.cfg, self.scale_info = session_scale(self.cfg, self.smap)
        # a place-truth file is checked against the map's size now, before the loop
        self.truth = read_session_truth(self.cfg, len(self.query_ds), len(self.smap.poses), self.frames)
        self.seconds["map"] = time.perf_counter() - self.t_start

    def localize(self) -> LoopTrace:
        from slam.pipeline.recognition import make_descriptor

        dc = self.cfg.slam.descriptor
        self.recorder = None
        if self.viewer is not None and self.viewer.enabled:  # the live rerun stream (slam.pipeline.viewer)
            self.recorder = SessionRecorder(self.viewer, self.smap, self.query_ds.rig, self.frames,
                                            f"{self.query} in {self.reference}")
        positions_abs, self.position_input = query_positions(self.cfg, self.query_ds)
        t0 = time.perf_counter()
        trace = localize(self.query_ds, self.smap, self.cfg, make_descriptor(dc.name, dc.params), self.progress,
                         self.frames, None if self.recorder is None else self.recorder.frame, positions_abs)
        self.seconds["localize"] = time.perf_counter() - t0
        self.frames = len(trace.timestamps)  # all of them, unless the loop stopped (trace.stopped)
        return trace

    def evaluate(self, trace: LoopTrace) -> tuple[dict[str, Any], Any]:
        from slam.pipeline.results import evaluate_session

        cfg, smap, t0 = self.cfg, self.smap, time.perf_counter()
        metrics, ev = evaluate_session(self.query, self.query_ds, smap, cfg, trace, self.frames, cfg.slam.output.plots,
                                       self.truth)
        self.seconds["evaluate"] = time.perf_counter() - t0
        map_source = map_config(cfg).slam.odometry.source
        metrics.update(odometry_health_metrics(trace, self.map_dir, cfg.slam.odometry.source, self.query, map_source))
        loc_s = self.seconds["localize"]
        metrics.update({
            "session_scale": self.scale_info,
            "frames": self.frames,
            "seconds": round(loc_s, 3),
            "fps": round(self.frames / max(loc_s, 1e-9), 3),
            "map_seconds": round(self.seconds["map"], 3),
            "map_stages_run": self.mres.stages_run,
            "position_input": self.position_input,
            "odometry": cfg.slam.odometry.source,
            "map_odometry": map_source,  # the source the map was built with (session.mapping.odometry)
            "place_recognition": cfg.slam.place_recognition.method,
            "descriptor": cfg.slam.descriptor.name,
            "ds": int(getattr(smap.recognizer, "ds", cfg.slam.place_recognition.ds)),
            "recipe": recipe_of(smap, cfg),
            "query": self.query,
            "reference": self.reference,
            "map_dir": str(self.map_dir.resolve()),
            "stage_seconds": stage_seconds(self.mres, self.seconds["map"], trace, loc_s, self.seconds["evaluate"]),
            "stopped": trace.stopped,  # None, or {frame, error}: the session could not go on past that frame
        })
        return metrics, ev

    def write(self, trace: LoopTrace, metrics: dict[str, Any], ev) -> SessionResult:
        from slam.pipeline.outputs import write_session

        cfg = self.cfg
        run_dir = make_run_dir(cfg.slam.output.root, self.query, self.output)
        cfg.save(run_dir / "config.yaml")
        t0 = time.perf_counter()
        files = write_session(run_dir, self.query, self.reference, self.smap, cfg, trace, ev, metrics)
        if self.recorder is not None and (rrd := self.recorder.close()) is not None:
            files["rerun"] = rrd
        metrics["stage_seconds"]["session"]["write outputs"] = round(time.perf_counter() - t0, 3)
        metrics["total_seconds"] = round(time.perf_counter() - self.t_start, 3)
        files["metrics.json"] = atomic_write_json(run_dir / "metrics.json", metrics)  # last, once
        if (stop := trace.stopped) is not None:
            if stop["error"] == INTERRUPTED:
                log.warning("interrupted: the %d frames before frame %d are evaluated and written to %s",
                            self.frames, stop["frame"], run_dir)
                raise KeyboardInterrupt
            raise SessionStoppedError(f"{self.query}: the session stopped at frame {stop['frame']} ({stop['error']}); "
                                      f"the {self.frames} frames before are evaluated and written to {run_dir} "
                                      "(metrics.json 'stopped')")
        return SessionResult(run_dir, self.query, self.reference, self.map_dir, metrics, files)


def run_session(query: str, map_ref: str | None, cfg: EffectiveConfig, output: Path | None = None,
                data_root: Path | None = None, progress: ProgressFn | None = None,
                viewer: ViewerOptions | None = None) -> SessionResult:
    """``Session(...).run()``: the whole `slam run` of ``query`` in the map of ``map_ref``."""
    return Session(query, map_ref, cfg, output, data_root, progress, viewer).run()
