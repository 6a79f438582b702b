"""Offline incremental SfM odometry with pycolmap 4.2 (CPU SIFT, sequential matching).

Offline source (see frontend.base.OfflineOdometrySource): ``step`` writes each image into a work
folder and returns a not-ok placeholder; ``finish()`` runs 1. SIFT extraction, 2. sequential
matching (``overlap`` neighbours), 3. incremental mapping, and returns one OdometryStep per frame
from the largest reconstruction. ``run_offline(images, timestamps)`` does both in one call.

Frames not registered in that model are reported ok=False with a pose guess interpolated between
the registered neighbours (the whole sequence is known offline); the step right after such a gap is
not-ok too, since its previous pose was a guess. Scale is arbitrary (sim3 evaluation). The
information is a constant (``rot_sigma_deg``, ``trans_sigma``, the latter in model units).
Defaults: 4096 SIFT features and 10 sequential neighbours register 51/51 KITTI snippet frames;
2048 features with 5 neighbours find no initial pair there (forward motion needs wider pairs).
With a rig the camera is PINHOLE with the rig's intrinsics, kept fixed; without one colmap
estimates a SIMPLE_RADIAL camera.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import shutil
import tempfile
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from frontend.base import OdometryStep, StereoRig, information_from_sigmas
from frontend.features import to_grey
from frontend.geometry_utils import inverse_pose

log = logging.getLogger(__name__)


class ColmapOdometry:
    """Params: workdir (None: a temporary folder, removed after finish), image ("left" | "rgb"; default
    whichever exists), max_image_size (1600), max_num_features (4096), overlap (10), num_threads (2),
    min_num_matches (15), rot_sigma_deg (0.2), trans_sigma (0.02, model units), init_min_tri_angle_deg
    (4.0), random_seed (0)."""

    name = "colmap"
    offline = True

    def __init__(self, rig: StereoRig | None = None, workdir: str | Path | None = None, image: str | None = None,
                 max_image_size: int = 1600, max_num_features: int = 4096, overlap: int = 10, num_threads: int = 2,
                 min_num_matches: int = 15, rot_sigma_deg: float = 0.2, trans_sigma: float = 0.02,
                 init_min_tri_angle_deg: float = 4.0, random_seed: int = 0) -> None:
        # pycolmap is an optional extra: say so now, not after every frame has been buffered.
        if importlib.util.find_spec("pycolmap") is None:
            raise ImportError("colmap odometry needs pycolmap, an optional extra: pip install 'deepseqslam[sfm]'")
        self.rig = rig
        self.workdir = None if workdir is None else Path(workdir)
        self.image = image
        self.max_image_size, self.max_num_features = max_image_size, max_num_features
        self.overlap, self.num_threads, self.min_num_matches = overlap, num_threads, min_num_matches
        self.init_min_tri_angle_deg, self.random_seed = init_min_tri_angle_deg, random_seed
        self.info = information_from_sigmas(np.radians(rot_sigma_deg), trans_sigma)
        self.reset()

    def reset(self) -> None:
        self._names: list[str] = []
        self._stamps: list[float] = []
        self._dir: Path | None = None
        self.registered: np.ndarray = np.zeros(0, bool)

    def _folder(self) -> Path:
        if self._dir is None:
            self._dir = Path(tempfile.mkdtemp(prefix="colmap_odom_")) if self.workdir is None else self.workdir
            (self._dir / "images").mkdir(parents=True, exist_ok=True)
        return self._dir

    def step(self, timestamp: float, images: Mapping[str, np.ndarray], points: np.ndarray | None = None) -> OdometryStep:
        import cv2

        key = self.image or ("left" if "left" in images else "rgb")
        if key not in images:
            raise ValueError(f"colmap odometry needs a '{key}' image, got {sorted(images)}")
        name = f"{len(self._names):06d}.png"
        path = self._folder() / "images" / name
        if not cv2.imwrite(str(path), to_grey(images[key], key)):
            raise OSError(f"could not write {path}")
        self._names.append(name)
        self._stamps.append(float(timestamp))
        return OdometryStep.failed(np.eye(4), "buffered for offline SfM")

    def run_offline(self, images: Sequence[Mapping[str, np.ndarray]], timestamps: Sequence[float]) -> list[OdometryStep]:
        self.reset()
        for t, im in zip(timestamps, images):
            self.step(t, im)
        return self.finish()

    def _reconstruct(self, folder: Path):
        with _colmap_log_level():
            return self._reconstruct_quiet(folder)

    def _reconstruct_quiet(self, folder: Path):
        import pycolmap

        db = folder / "database.db"
        if db.exists():
            db.unlink()
        reader = pycolmap.ImageReaderOptions()
        if self.rig is not None:
            c = self.rig.left
            reader.camera_model = "PINHOLE"
            reader.camera_params = f"{c.fx},{c.fy},{c.cx},{c.cy}"
        ext = pycolmap.FeatureExtractionOptions()
        ext.max_image_size = self.max_image_size
        ext.num_threads = self.num_threads
        ext.sift.max_num_features = self.max_num_features
        pycolmap.extract_features(db, folder / "images", image_names=self._names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu)
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = self.overlap
        match = pycolmap.FeatureMatchingOptions()
        match.num_threads = self.num_threads
        pycolmap.match_sequential(db, matching_options=match, pairing_options=pairing, device=pycolmap.Device.cpu)
        opts = pycolmap.IncrementalPipelineOptions()
        opts.num_threads = self.num_threads
        opts.min_num_matches = self.min_num_matches
        opts.random_seed = self.random_seed  # reproducible RANSAC / initial pair choice
        # Driving sequences are forward motion: colmap's initial-pair defaults (>= 16 deg
        # triangulation angle, forward-motion ratio <= 0.95) reject every KITTI pair at random.
        opts.mapper.init_min_tri_angle = self.init_min_tri_angle_deg
        opts.mapper.init_max_forward_motion = 1.0
        if self.rig is not None:  # known intrinsics: keep them
            opts.ba_refine_focal_length = False
            opts.ba_refine_principal_point = False
            opts.ba_refine_extra_params = False
        (folder / "sparse").mkdir(exist_ok=True)
        models = pycolmap.incremental_mapping(db, folder / "images", folder / "sparse", opts)
        return max(models.values(), key=lambda r: r.num_reg_images()) if models else None

    def finish(self) -> list[OdometryStep]:
        """Run the SfM over the buffered frames; one OdometryStep per frame, in order."""
        n = len(self._names)
        if n == 0:
            return []
        folder = self._folder()
        try:
            rec = self._reconstruct(folder)
            poses: dict[int, np.ndarray] = {}
            if rec is not None:
                for img in rec.images.values():
                    if img.has_pose:
                        T_cam_world = np.eye(4)
                        T_cam_world[:3] = img.cam_from_world().matrix()
                        poses[self._names.index(img.name)] = inverse_pose(T_cam_world)
        finally:
            if self.workdir is None:
                shutil.rmtree(folder, ignore_errors=True)
                self._dir = None
        self.registered = np.array([k in poses for k in range(n)])
        log.info("colmap registered %d of %d frames", len(poses), n)
        return self._steps(poses, n)

    def _steps(self, poses: dict[int, np.ndarray], n: int) -> list[OdometryStep]:
        if not poses:
            return [OdometryStep.failed(np.eye(4), "SfM failed: no reconstruction")] * n
        reg = sorted(poses)
        # Guess the unregistered frames' poses: interpolate positions, hold the nearest rotation.
        T_w = []
        for k in range(n):
            if k in poses:
                T_w.append(poses[k])
                continue
            j = int(np.searchsorted(reg, k))
            a, b = reg[max(j - 1, 0)], reg[min(j, len(reg) - 1)]
            T = poses[a].copy()
            if a != b:
                w = (k - a) / (b - a)
                T[:3, 3] = (1 - w) * poses[a][:3, 3] + w * poses[b][:3, 3]
            T_w.append(T)
        steps = [OdometryStep(np.eye(4), np.zeros((6, 6)), 0 in poses, 0, True, "first frame" if 0 in poses else "not registered")]
        for k in range(1, n):
            rel = inverse_pose(T_w[k - 1]) @ T_w[k]
            if k in poses and (k - 1) in poses:
                steps.append(OdometryStep(rel, self.info.copy(), True, 0, True, ""))
            else:
                steps.append(OdometryStep.failed(rel, "not registered by SfM" if k not in poses else "previous frame not registered"))
        return steps


@contextlib.contextmanager
def _colmap_log_level():
    """colmap logs every image and BA step at glog INFO straight to stderr (hundreds of lines a
    run); pass those through only when this module's own INFO logs are on (``slam --verbose``)."""
    import pycolmap

    prev = pycolmap.logging.minloglevel
    if not log.isEnabledFor(logging.INFO):
        pycolmap.logging.minloglevel = int(pycolmap.logging.Level.WARNING)
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = prev
