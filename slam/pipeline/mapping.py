"""The mapping session: odometry (+ GPS) -> pose graph with in-session loop closures -> map.

Stages (each resumable, see ``stages.py``), numbered as in the map folder's markers:
  1-2. frames     one pass over the reference: odometry (``odometry.npz``), global descriptors
                  (``descriptors.npy``) and thumbnails (``thumbnails.npy``) of every frame
  3. loops        place recognition of the reference against itself (recent frames excluded),
                  geometrically verified where the images allow (``loops.json``)
  4. graph        pose graph: odometry + GPS + loop closures, batch-optimised (``graph_poses.npy``)
  5. training     the place recognizer fitted on the map (DeepSeqSLAM trains, with checkpoints)
  6. save         the map via backend.map_store (keyframes, poses, descriptors, thumbnails, model)
Every reference frame is a keyframe: the recognizer names reference frames, and the map keeps the
pose of each one (a few hundred to a few thousand frames, small enough).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.types import NodeKey, PlaceConstraint, RobustKernel
from frontend.base import information_from_sigmas
from slam.datasets.base import Dataset
from slam.datasets.registry import data_root as resolve_root, open_sequence
from slam.errors import MapError
from slam.fileio import NPZ_READ_ERRORS, atomic_path, atomic_write_json
from slam.pipeline.adapters import gps_by_frame, gps_measurement, planar_axes, planar_positions, rig_up
from slam.pipeline.framepass import run_frame_pass
from slam.pipeline.mapfile import COVARIANCES
from slam.pipeline.odometry import OdometryChain
from slam.pipeline.odometry_health import odometry_health, report_health
from slam.pipeline.outputs import safe_name
from slam.pipeline.recognition import make_descriptor
from slam.pipeline.scale import SceneScale, map_scale, resolve_scale
from slam.pipeline.settings import EffectiveConfig, fallback_information
from slam.pipeline.stages import ProgressFn, StageSpec, StageStore, fingerprint, stage_fingerprints
from slam.pipeline.verify import Verifier

log = logging.getLogger(__name__)

MAP_META = "session_map.json"

def recipe_defaults(cfg) -> dict:
    """The recognizer's defaults for the configured method and descriptor (``default_params``,
    ``default_augment``): the training stage depends on them, and no config field holds them."""
    from slam.pipeline.recognition import default_augment, default_params

    return {"params": default_params(cfg.slam.place_recognition.method, cfg.slam.descriptor.name),
            "augment": default_augment(cfg.slam.descriptor.name)}


# The stages and what each reads (the fingerprints come from this, see stages.StageSpec). A stage
# whose code changes its products for the same inputs bumps its version.
MAP_STAGES: tuple[StageSpec, ...] = (
    # 2: PnP RANSAC capped at 2000 iterations (was 100); 5: back to one source for the whole pass
    # (3-4, a fresh source per chunk, broke the Nordland session, see framepass.run_frame_pass); 6: GPS
    # steps of the rig's camera, heading from a centred line fit, share-of-interval information; 7:
    # RGB-D's dense fallback and its information scale by rig.depth_registered
    StageSpec("frames", 7, ("slam.odometry.source", "slam.odometry.params", "slam.descriptor.name",
                            "slam.descriptor.params")),
    # scale 5, loops 3, graph 6: a scale-free (mono) chain is put in metres by the GPS first; loops 3:
    # a monocular map verifies by the essential matrix (no depth image)
    # the GPS sigma sets the window a scale-free chain is scaled over (MapBuilder.metric), so the
    # measured scale depends on it
    StageSpec("scale", 5, ("slam.backend.gps_sigma_m",), ("frames",)),  # 2: + the gap errors; 3: + turn_deg; 4: over good steps only
    # loops v4: verification's detector lowers its threshold on views with too few keypoints
    StageSpec("loops", 4, ("session.mapping.loop_method", "session.mapping.loop_exclude_frames", "session.mapping.loop_min_score",
                           "session.verification.enabled", "session.relocalization.consistency_window", "slam.place_recognition.ds"), ("frames",)),
    # graph v2: failed steps never surer than the first guess
    StageSpec("graph", 6, ("slam.backend", "session.loss.fallback_rot_sigma_rad", "session.loss.fallback_trans_sigma_m",
                           "session.loss.fallback_gap_rot_rad", "session.loss.fallback_gap_trans_m",
                           "session.verification.sigma_m", "session.verification.sigma_deg"), ("frames", "scale", "loops")),
    # place_recognition.positions decides the network's position input: a map trained without it
    # must not be reused silently by a run that asks for it
    # v2: the integrator starts linear (loop_closure.deepseqslam.gains): a map's network is refitted
    # the library's recipe defaults too (derived): a release that changes them (2048 units) refits
    StageSpec("training", 2, ("slam.place_recognition", "slam.training", "session.mapping.augment_copies"), ("frames", "graph"),
              derived=recipe_defaults),
    StageSpec("save", 2, (), ("frames", "scale", "loops", "graph", "training")),  # v2: T_gt_map over view points
)


@dataclass
class MapBuildResult:
    map_dir: Path
    reference: str
    stages_run: list[str]
    seconds: float
    summary: dict[str, Any] = field(default_factory=dict)
    stage_seconds: dict[str, float] = field(default_factory=dict)  # per stage, run or loaded


def map_variant(cfg: EffectiveConfig, reference: str) -> str:
    """The map folder's name under its reference: what a whole map depends on, readable.

    Odometry source, descriptor (name + parameter fingerprint), recognizer and the loader options
    (render size, town seed: their fingerprint): a run with another of these builds its own map
    beside the others instead of rebuilding (and so destroying) the one map of the reference.
    Finer settings (gates, training) are stage fingerprints inside a folder.
    """
    cfg = map_config(cfg)
    c = cfg.slam
    opts = fingerprint(dataset_options(reference, cfg))[:8]
    return safe_name(f"{c.odometry.source}__{descriptor_key(cfg)}__{c.place_recognition.method}__{opts}")


def map_config(cfg: EffectiveConfig) -> EffectiveConfig:
    """The config the map is built and read with: ``cfg`` itself, or with ``odometry`` set to
    ``session.mapping.odometry`` / ``odometry_params`` when given (the survey's source). Its
    stage fingerprints are then those of a session run with that source: its map is reused."""
    from dataclasses import replace

    m = cfg.session.mapping
    if m.odometry is None:
        return cfg
    from slam.config import OdometryConfig

    odo = OdometryConfig(source=str(m.odometry), params=dict(m.odometry_params))
    mapping = replace(m, odometry=None, odometry_params={})
    return EffectiveConfig(replace(cfg.slam, odometry=odo), replace(cfg.session, mapping=mapping))


def default_map_dir(cfg: EffectiveConfig, reference: str) -> Path:
    """``<results>/maps/<reference>/<variant>`` (see ``map_variant``: named by the map's source, ``map_config``)."""
    return Path(cfg.slam.output.root) / "maps" / safe_name(reference) / map_variant(cfg, reference)


def descriptor_key(cfg: EffectiveConfig) -> str:
    return f"{cfg.slam.descriptor.name}-{fingerprint(cfg.slam.descriptor.params)}"


def dataset_options(spec: str, cfg: EffectiveConfig) -> dict[str, Any]:
    """Loader options: ``session.dataset_options``, and for the generated town no LiDAR scans
    unless the odometry uses them (they cost render time and nothing else reads them)."""
    from slam.datasets.registry import resolve_spec

    opts = dict(cfg.session.dataset_options)
    if resolve_spec(spec).loader.name == "synthetic" and cfg.slam.odometry.source != "kiss-icp":
        opts.setdefault("lidar", False)
    return opts


def open_dataset(spec: str, data_root: Path | None, cfg: EffectiveConfig) -> Dataset:
    return open_sequence(spec, data_root, **dataset_options(spec, cfg))


def _align_to_gps(chain_poses: np.ndarray, ds: Dataset) -> np.ndarray:
    """Initial map-frame poses: the odometry chain rigidly aligned (Umeyama) to the GPS fixes, so
    the batch solve starts near the answer. (N, 4, 4); unchanged without >= 3 spread-out fixes."""
    from evo.core.geometry import umeyama_alignment

    fixes = gps_by_frame(ds)
    idx = [k for k in sorted(fixes) if k < len(chain_poses)]
    pos = [np.asarray(fixes[k].position, dtype=np.float64) for k in idx]
    if len(idx) < 3:
        return chain_poses
    x = chain_poses[idx, :3, 3].T
    y = np.array(pos).T
    if np.ptp(x, axis=1).max() < 1.0:
        return chain_poses
    R, t, _ = umeyama_alignment(x, y, False)
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = R, t
    return A @ chain_poses


class MapBuilder:
    """Runs the stages for one reference traversal into ``map_dir``."""

    def __init__(self, reference: str, cfg: EffectiveConfig, map_dir: Path, data_root: Path | None,
                 progress: ProgressFn | None = None) -> None:
        self.reference = reference
        self.cfg = cfg
        self.dir = Path(map_dir)
        self.data_root = data_root
        self.progress = progress
        self.stages = StageStore(self.dir)
        self.ran: list[str] = []
        self.ds = open_dataset(reference, data_root, cfg)
        self.n = len(self.ds)
        if self.n < 2:
            raise MapError(f"{reference}: a map needs at least 2 frames, the traversal has {self.n}")
        self.inputs = (reference, dataset_options(reference, cfg), self.n)
        self.fp = stage_fingerprints(MAP_STAGES, cfg, self.inputs)

    def _p(self, stage: str, done: int, total: int) -> None:
        if self.progress is not None:
            self.progress(stage, done, total)

    # 1-2. one pass over the frames: odometry, descriptors, thumbnails -----------------------
    def frames(self) -> tuple[OdometryChain, np.ndarray]:
        fp = self.fp["frames"]
        paths = [self.dir / "odometry.npz", self.dir / "descriptors.npy", self.dir / "thumbnails.npy",
                 self.dir / "cloud_points.npy"]
        if self.stages.done("frames", fp) and all(p.exists() for p in paths):
            try:
                chain, D = OdometryChain.load(paths[0]), np.load(paths[1])
                self._p("map: odometry + descriptors", self.n, self.n)
                return chain, D
            except NPZ_READ_ERRORS as exc:  # damaged since: redo the pass
                log.warning("%s: a product of the frame pass is unreadable (%s): redoing the pass", self.dir, exc)
        c, d = self.cfg.slam.odometry, self.cfg.slam.descriptor
        # chunks of the pass are kept (per fingerprint) so an interrupted pass resumes
        res = run_frame_pass(self.ds, c.source, c.params, make_descriptor(d.name, d.params),
                             self.dir / "frames" / fp, self._p, "map: odometry + descriptors",
                             prefetch=self.cfg.session.prefetch_frames)
        res.chain.save(paths[0])
        report_health(odometry_health(res.chain.ok, res.chain.rel, c.source), f"map of {self.reference}")
        for path, arr in ((paths[1], res.descriptors), (paths[2], res.thumbnails), (paths[3], res.cloud)):
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    np.save(f, arr)
        self.stages.mark("frames", fp, failed_steps=int((~res.chain.ok).sum()), dim=int(res.descriptors.shape[1]))
        import shutil

        shutil.rmtree(self.dir / "frames", ignore_errors=True)  # the whole pass is saved now
        self.ran.append("frames")
        return res.chain, res.descriptors

    def metric(self, chain: OdometryChain) -> OdometryChain:
        """A scale-free source's chain (mono) in metres, each step at the scale the GPS fixes
        around it give (``metric_scale``); any other chain unchanged."""
        from slam.odometry_run import scale_free
        from slam.pipeline.metric_scale import scaled_step, window_scales

        c = self.cfg.slam.odometry
        if not scale_free(c.source, c.params):
            return chain
        fixes = gps_by_frame(self.ds)
        fixes = {k: f for k, f in fixes.items() if k < len(chain.rel)}
        if len(fixes) < 3:
            log.warning("map of %s: %s odometry has no metric scale and the traversal has no GPS: the map "
                        "stays in the source's own drifting units (give odometry.params.scale_from)",
                        self.reference, c.source)
            return chain
        ks = np.array(sorted(fixes))
        G = np.stack([np.asarray(fixes[k].position, np.float64) for k in ks])
        fit = window_scales(chain.poses(), ks, G, self.cfg.slam.backend.gps_sigma_m)
        rel, info = chain.rel.copy(), chain.information.copy()
        for k in range(1, len(rel)):
            rel[k], info[k] = scaled_step(chain.rel[k], chain.information[k], fit.scale[k], fit.rel_sigma[k],
                                          shared_steps=fit.frames[k], speed=fit.speed[k])
        log.info("map of %s: %s chain scaled by the GPS (median %.3g m per unit, %.3g-%.3g)", self.reference,
                 c.source, float(np.median(fit.scale)), float(np.min(fit.scale)), float(np.max(fit.scale)))
        return OdometryChain(chain.timestamps, rel, info, chain.ok)

    # 3. in-session loop closures ---------------------------------------------------------------
    def loops(self, chain: OdometryChain, D: np.ndarray) -> list[dict]:
        from slam.pipeline.loops import find_loop_closures

        path = self.dir / "loops.json"
        if self.stages.done("loops", self.fp["loops"]) and path.exists():
            import json

            try:
                loops = json.loads(path.read_text())["loops"]
                self._p("map: loop closures", 1, 1)
                return loops
            except (ValueError, KeyError, TypeError, OSError) as exc:  # damaged since: search again
                log.warning("%s unreadable (%s): searching the loop closures again", path, exc)
        from slam.odometry_run import MONOCULAR_SOURCES

        mono = self.cfg.slam.odometry.source in MONOCULAR_SOURCES  # one camera: no depth image (run.py)
        verifier = Verifier.for_dataset(self.ds, depth=not mono) if self.cfg.session.verification.enabled else None
        loops = find_loop_closures(self.ds, chain, D, self.cfg, verifier, self._p)
        atomic_write_json(path, {"loops": loops})
        self.stages.mark("loops", self.fp["loops"], count=len(loops))
        self.ran.append("loops")
        return loops

    # 4. pose graph -----------------------------------------------------------------------------
    def graph(self, chain: OdometryChain, loops: list[dict]) -> np.ndarray:
        path, cov_path = self.dir / "graph_poses.npy", self.dir / COVARIANCES
        if self.stages.done("graph", self.fp["graph"]) and path.exists() and cov_path.exists():
            self._p("map: pose graph", 1, 1)
            return np.load(path)
        # (a map of a release before the covariances re-solves its graph: the same poses, now with
        # their marginals; the stages after it keep their fingerprints and are not rerun)
        from backend.graph import PoseGraph
        from backend.types import PoseGraphParams

        b = self.cfg.slam.backend
        params = PoseGraphParams(**{k: v for k, v in b.params.items() if k in PoseGraphParams.__dataclass_fields__})
        g = PoseGraph(params)
        fixes = gps_by_frame(self.ds)
        has_gps = bool(fixes)
        init = _align_to_gps(chain.poses(), self.ds) if has_gps else chain.poses()
        g.add_node(NodeKey(0, 0), init[0])
        fails = 0  # failed steps in a row: their constant-velocity guesses drift (settings.fallback_information)
        for k in range(1, self.n):
            good = chain.ok[k] and np.any(chain.information[k])
            fails = 0 if good else fails + 1
            info = chain.information[k] if good else fallback_information(self.cfg.session, fails)
            g.add_node(NodeKey(0, k), init[k])
            g.add_odometry(NodeKey(0, k - 1), NodeKey(0, k), chain.rel[k], info)
        n_gps = 0
        for k, fix in sorted(fixes.items()):
            g.add_gps(gps_measurement(0, k, fix, b.gps_sigma_m))
            n_gps += 1
        if b.level_sigma_deg is not None:  # the world's up: GPS's third axis, else the first body's up
            up_body = up = rig_up(self.ds.rig)
            if has_gps:
                up = np.eye(3)[3 - sum(planar_axes(np.stack([f.position for f in fixes.values()])))]
            for k in range(self.n):
                g.add_attitude(NodeKey(0, k), up, up_body, np.radians(b.level_sigma_deg))
        for lc in loops:
            T = None if lc.get("T_i_j") is None else np.asarray(lc["T_i_j"], dtype=np.float64)
            g.add_place_constraint(PlaceConstraint(
                NodeKey(0, int(lc["i"])), NodeKey(0, int(lc["j"])), T,
                _verified_info(self.cfg), b.place_position_sigma_m, RobustKernel(b.kernel), b.kernel_param, float(lc["score"])))
        self._p("map: pose graph", 0, 1)
        g.update()
        # LM with the robust kernels (GNC cannot clone the custom position-only factors, see report)
        stats = g.optimize_batch("lm")
        poses = g.trajectory(0).poses
        # each pose's marginal covariance (6, 6; rotation then translation, its body frame): what
        # the map itself is sure of, for sessions that weigh the map against other absolute
        # measurements (their own GPS, Track.add_constraint)
        cov = np.stack([g.marginal_covariance(NodeKey(0, k)) for k in range(self.n)])
        for p_, a in ((path, poses), (cov_path, cov)):
            with atomic_path(p_) as tmp:
                with open(tmp, "wb") as f:
                    np.save(f, a)
        self.stages.mark("graph", self.fp["graph"], gps=n_gps, loops=len(loops), outliers=len(stats.outliers),
                         final_error=stats.final_error)
        self._p("map: pose graph", 1, 1)
        self.ran.append("graph")
        return poses

    # 5. recognizer -----------------------------------------------------------------------------
    def train(self, D: np.ndarray, poses: np.ndarray, axes: tuple[int, int]) -> Path:
        from slam.pipeline.placemodel import fit_place_model

        model_dir = self.dir / "model"
        if self.stages.done("training", self.fp["training"]) and model_dir.exists():
            self._p("map: training", 1, 1)
            return model_dir
        aug = None
        copies = self.cfg.session.mapping.augment_copies
        if copies is None:
            from slam.pipeline.recognition import default_augment

            copies = default_augment(self.cfg.slam.descriptor.name)
        from loop_closure.registry import recognizer_info

        if copies and recognizer_info(self.cfg.slam.place_recognition.method).augmented:
            from slam.vpr_run import reference_augmentation

            d = self.cfg.slam.descriptor
            self._p("map: augmented reference copies", 0, 1)
            aug = reference_augmentation(self.ds, d.name, d.params, self.n, copies, self.cfg.slam.training.seed)
            self._p("map: augmented reference copies", 1, 1)
        fit_place_model(self.cfg, D, planar_positions(poses, axes), model_dir, self._p, "map: training", aug)
        from slam.pipeline.mapfile import model_digests

        self.stages.mark("training", self.fp["training"], model_files=model_digests(self.dir))
        self.ran.append("training")
        return model_dir

    # 6. save -----------------------------------------------------------------------------------
    def scale(self, chain: OdometryChain) -> SceneScale:
        """The reference's scene depth and frame spacing (``scale.json``, measured once per frame pass)."""
        fp = self.fp["scale"]
        stale = not self.stages.done("scale", fp)
        sc = map_scale(self.dir, lambda: self.ds, chain.poses(), remeasure=stale, ok=chain.ok)
        if stale:
            self.stages.mark("scale", fp)
        return sc

    def save(self, poses: np.ndarray, D: np.ndarray, axes: tuple[int, int], loops: list[dict]) -> None:
        from slam.pipeline.mapfile import save_session_map

        fp = self.fp["save"]
        from slam.pipeline.mapfile import recorded_model_files

        # a retrained model is saved again (its digests, from the training marker, go into the
        # map's record); a model damaged since is left for the load to report
        trained = self.stages.info("training").get("model_files")
        if self.stages.done("save", fp) and (self.dir / MAP_META).exists() and recorded_model_files(self.dir) == trained:
            return
        root = resolve_root(self.data_root)
        save_session_map(self.dir, self.ds, self.reference, root.resolve(), self.cfg, poses, D, axes, loops,
                         dataset_options(self.reference, self.cfg), self._p)
        self.stages.mark("save", fp)
        self.ran.append("save")

    def run(self) -> MapBuildResult:
        from slam.pipeline.timing import StageClock

        clock = StageClock()  # each stage's wall time, loaded or run (stage_seconds of metrics.json)
        t0 = time.perf_counter()
        with clock("frames"):
            chain, D = self.frames()
            chain = self.metric(chain)
        with clock("scale"):
            self.cfg, _ = resolve_scale(self.cfg, self.scale(chain))
        # the later stages read gates derived from the scale: fingerprint the resolved config
        self.fp = stage_fingerprints(MAP_STAGES, self.cfg, self.inputs)
        with clock("loops"):
            loops = self.loops(chain, D)
        with clock("graph"):
            poses = self.graph(chain, loops)
        axes = planar_axes(poses[:, :3, 3])
        with clock("training"):
            self.train(D, poses, axes)
        with clock("save"):
            self.save(poses, D, axes, loops)
        summary = {"frames": self.n, "loop closures": len(loops), "stages run": ", ".join(self.ran) or "none (resumed)",
                   "seconds": round(time.perf_counter() - t0, 2)}
        return MapBuildResult(self.dir, self.reference, self.ran, time.perf_counter() - t0, summary,
                              {k: v["seconds"] for k, v in clock.to_json().items()})


def _verified_info(cfg: EffectiveConfig) -> np.ndarray:
    s = cfg.session
    return information_from_sigmas(np.radians(s.verification.sigma_deg), s.verification.sigma_m)


def build_map(reference: str, cfg: EffectiveConfig, map_dir: Path | None = None, data_root: Path | None = None,
              progress: ProgressFn | None = None) -> MapBuildResult:
    """Build (or resume building) the map of ``reference`` in ``map_dir`` (with the map's own
    odometry source, ``map_config``)."""
    cfg = map_config(cfg)
    map_dir = Path(map_dir) if map_dir is not None else default_map_dir(cfg, reference)
    map_dir.mkdir(parents=True, exist_ok=True)
    return MapBuilder(reference, cfg, map_dir, data_root, progress).run()
