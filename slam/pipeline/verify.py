"""Geometric verification of a place match between two frames (``loop_closure.verification``),
adapted from Frames (image, depth, calibration) and expressed in the body frame."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from frontend.base import StereoRig
from slam.datasets.base import Dataset, Frame
from slam.geometry import inverse
from slam.pipeline.adapters import place_image_name

log = logging.getLogger(__name__)

MAP_DEPTH = "map_depth"  # a reference frame's depth triangulated from the map (not a sensor's)
FEATURES_KEY = "verification_features"  # a reference frame's kept ImageFeatures (no image read)
FEATURES_VERSION = 2  # of the stored features file (bump when extraction changes; 2: the adaptive threshold)


@dataclass(frozen=True)
class Verification:
    """T_query_ref: (4, 4) pose of the reference frame's body in the query frame's body, metric
    (PnP on depth), or None when only the direction is known (essential matrix): the match is then
    geometrically confirmed but gives no metric constraint."""

    T_query_ref: np.ndarray | None
    inliers: int
    message: str = ""
    # essential matrix (no depth): the rotation alone, as T_query_ref's rotation with zero translation
    R_query_ref: np.ndarray | None = None


class Verifier:
    """Verifies matches between frames of traversals recorded with one camera (same K)."""

    def __init__(self, rig: StereoRig, params: dict, depth: bool = True, reference_depth: bool | None = None) -> None:
        self.rig = rig
        self.params = dict(params)
        self.depth = depth
        # a reference frame's depth image: the map's sensor, which need not be the query's
        self.reference_depth = depth if reference_depth is None else bool(reference_depth)
        # the last query image and its features: a frame verified against several places (its
        # match, then the map place nearest the estimate; the candidates of a relocalization)
        # is detected once
        self._query: tuple[np.ndarray, object] | None = None

    @staticmethod
    def for_dataset(dataset: Dataset, params: dict | None = None, depth: bool = True,
                    reference_depth: bool | None = None) -> "Verifier | None":
        """A verifier when the dataset has a calibrated camera; None otherwise (e.g. Nordland's
        uncalibrated 64x32 frames): matches then stay appearance-only. ``params``: keyword
        arguments of ``loop_closure.verification.verify`` (default: its own defaults). ``depth``
        False: the session's sensor is one camera (monocular odometry): the frames' depth images
        are not its data, so matches verify by the essential matrix (rotation, no metric pose).
        ``reference_depth``: whether the reference frames' depth images are the map's data (None:
        as ``depth``); a map surveyed with depth gives a monocular query metric PnP."""
        if dataset.rig is None:
            return None
        return Verifier(dataset.rig, params or {}, depth, reference_depth)

    def _depth(self, frame: Frame, reference: bool = False) -> np.ndarray | None:
        d = frame.images.get(MAP_DEPTH)  # the map's own structure (MapStructure), on a reference frame
        if d is None and (self.reference_depth if reference else self.depth):
            d = frame.images.get("depth")
        if d is None:
            return None
        d = np.asarray(d)
        # float depth is metres (the Frame contract); integer depth is in rig.depth_scale units
        return d.astype(np.float64) if d.dtype.kind == "f" else d.astype(np.float64) / self.rig.depth_scale

    @property
    def features(self) -> str:
        return str(self.params.get("features", "orb"))

    def frame_features(self, frame: Frame, reference: bool = False):
        """``loop_closure.verification.ImageFeatures`` of a frame (its place image, with its depth
        or, on a reference frame (``reference``), the map's), as ``verify`` would compute them;
        None without a place image."""
        from loop_closure.verification import extract_features

        name = place_image_name(frame)
        if name is None:
            return None
        return extract_features(frame.images[name], self.features, depth=self._depth(frame, reference))

    def _query_features(self, query: Frame):
        """``frame_features`` of the query, kept for the next call on the same image object."""
        from loop_closure.verification import FEATURES

        if self.features not in FEATURES:
            from slam.errors import ConfigError

            raise ConfigError(f"verification parameters {self.params}: unknown features {self.features!r}; "
                              f"choose from {', '.join(FEATURES)}")
        image = query.images[place_image_name(query)]
        if self._query is None or self._query[0] is not image:
            self._query = (image, self.frame_features(query))
        return self._query[1]

    def verify(self, query: Frame, ref: Frame) -> Verification | None:
        """None: rejected. Otherwise a Verification (metric pose when a depth image exists). ``ref``
        may carry its kept features (``FEATURES_KEY``, ``ReferenceFeatures``) instead of images."""
        from loop_closure.verification import verify

        name = place_image_name(query)
        ref_image, ref_depth = ref.images.get(FEATURES_KEY), None
        if ref_image is None:
            if name is None or name not in ref.images:
                return None
            ref_image, ref_depth = ref.images[name], self._depth(ref, reference=True)
        elif name is None:
            return None
        try:
            res = verify(self._query_features(query), ref_image, self.rig.left.K,
                         ref_depth=ref_depth, **self.params)
        except TypeError as exc:
            from slam.errors import ConfigError

            raise ConfigError(f"verification parameters {self.params}: {exc}") from None
        if not res.ok:
            return None
        # verify gives T_ref_query (query camera -> reference camera); the graph wants T_query_ref
        T_cam = inverse(np.asarray(res.T_ref_query, dtype=np.float64))
        B = self.rig.T_body_left
        if not res.metric:
            T_cam[:3, 3] = 0.0  # a unit direction: the rotation is what it measures
            return Verification(None, res.inliers, res.message, (B @ T_cam @ inverse(B))[:3, :3])
        return Verification(B @ T_cam @ inverse(B), res.inliers, res.message)


class MapStructure:
    """Reference frames with the map's own structure for a session without depth (monocular):
    ``frame(r)`` is the reference frame r whose sensor depth is dropped and whose ``map_depth`` is
    triangulated (``loop_closure.verification.triangulated_depth``) between r and the map frame
    nearest ``baseline_m`` away on either side, from their map poses. A match then verifies to a
    metric pose by PnP, as ORB-SLAM relocalizes a monocular camera against its map points; the
    scale is the map's (GPS-anchored, or whatever made the map metric).

    ref(r): the reference Frame r; map_poses (N, 4, 4) body poses; baseline_m: the wanted
    distance between two keyframes (the data's scale: the consistency span, a quarter of the scene
    depth: farther, KLT loses a forward-moving camera's points). Nothing is cached here: a session
    reads it through ``ReferenceFeatures``, which keeps each frame's features once extracted."""

    def __init__(self, ref, map_poses: np.ndarray, rig: StereoRig, params: dict, baseline_m: float) -> None:
        self.ref, self.P, self.rig, self.baseline_m = ref, np.asarray(map_poses, np.float64), rig, float(baseline_m)
        self.params = {k: v for k, v in params.items() if k in ("features",)}

    def _partners(self, r: int, max_frames: int = 50) -> list[int]:
        """The first map frame before r and the first after it (along the traversal, at most
        ``max_frames`` away) that is ``baseline_m`` from r; a side without one gives none."""
        out = []
        for step in (-1, 1):
            j = r + step
            while 0 <= j < len(self.P) and abs(j - r) <= max_frames:
                if np.linalg.norm(self.P[j, :3, 3] - self.P[r, :3, 3]) >= self.baseline_m:
                    out.append(j)
                    break
                j += step
        return out

    def frame(self, r: int) -> Frame:
        from dataclasses import replace

        from loop_closure.verification import triangulated_depth

        f = self.ref(int(r))
        name = place_image_name(f)
        images = {k: v for k, v in f.images.items() if k not in ("depth", "right")}
        if name is None:
            return replace(f, images=images)
        depth = np.zeros(np.asarray(f.images[name]).shape[:2])
        B = self.rig.T_body_left
        for j in self._partners(int(r)):  # the union of both sides' points (KLT keeps a side's share)
            T_other = inverse(self.P[j] @ B) @ (self.P[r] @ B)  # camera r -> camera j
            d, _ = triangulated_depth(f.images[name], self.ref(j).images[name], self.rig.left.K, T_other, **self.params)
            depth = np.where(depth > 0, depth, d)
        images[MAP_DEPTH] = depth
        return replace(f, images=images)


class ReferenceFeatures:
    """Reference frames for verification whose features are kept in the map folder: ``frame(r)``
    reads (renders, decodes) and extracts reference frame r once, ever; later sessions in the
    same map get a Frame holding only its features (``FEATURES_KEY``), with no image read. A
    map keeps its keyframes' descriptors, as ORB-SLAM's does.

    read(r): the reference Frame r (``MapStructure.frame`` for a monocular session); verifier:
    the session's ``Verifier``; path: the features file (None: kept for this session only);
    timestamps: the reference's (N,). ``save`` writes what this session added (atomically; a
    file that does not read is warned about and rebuilt, never trusted). Not the map store's own
    ``features.npz`` (``backend.map_store.KeyframeFeatures``): that is written whole with the map
    and checksummed in its map.json, for every keyframe (~10 s more per cold build here); this file
    grows with the frames sessions actually verify."""

    def __init__(self, read, verifier: Verifier, path, timestamps: np.ndarray) -> None:
        from pathlib import Path

        self.read, self.verifier, self.ts = read, verifier, np.asarray(timestamps)
        self.path = None if path is None else Path(path)
        self._feats: dict[int, object] = {}
        self._added = 0
        self.hits = 0
        if self.path is not None and self.path.exists():
            try:
                self._feats = _read_features(self.path, verifier.features)
            except (OSError, ValueError, KeyError) as exc:
                log.warning("%s: unreadable (%s); the reference features are extracted again", self.path, exc)

    @staticmethod
    def file_for(map_dir, verifier: Verifier, source: str, *map_arrays: np.ndarray) -> "object":
        """The features file of a map folder for this verifier: one per detector, depth source
        (sensor or map structure), camera (K) and the digest of ``map_arrays`` (the map's place
        descriptors, which change with its images; and its poses where the map structure's depth
        is triangulated from them), so a rebuilt map never reads another map's features."""
        import hashlib
        from pathlib import Path

        from slam.pipeline.stages import fingerprint

        digest = hashlib.sha256()
        for a in map_arrays:
            digest.update(np.ascontiguousarray(a).tobytes())
        key = fingerprint(FEATURES_VERSION, verifier.features, source, np.round(verifier.rig.left.K, 6).tolist(),
                          digest.hexdigest())
        return Path(map_dir) / f"verification_features-{key}.npz"

    def frame(self, r: int) -> Frame:
        r = int(r)
        f = self._feats.get(r)
        if f is not None:
            self.hits += 1
            return Frame(r, float(self.ts[r]), {FEATURES_KEY: f})
        ref = self.read(r)
        f = self.verifier.frame_features(ref, reference=True)
        if f is None:
            return ref
        self._feats[r] = f
        self._added += 1
        from dataclasses import replace

        return replace(ref, images={**ref.images, FEATURES_KEY: f})

    def save(self) -> None:
        if self.path is None or not self._added:
            return
        _write_features(self.path, self._feats)
        log.info("%s: %d reference frames' features (%d new)", self.path.name, len(self._feats), self._added)
        self._added = 0


def _write_features(path, feats: dict) -> None:
    """One .npz: the frames, the offsets of their keypoints and all keypoints concatenated."""
    from slam.fileio import atomic_path

    frames = np.array(sorted(feats), np.int64)
    fs = [feats[int(r)] for r in frames]
    off = np.concatenate([[0], np.cumsum([len(f) for f in fs])]).astype(np.int64)
    dim = fs[0].desc.shape[1] if fs else 0
    has_depth = np.array([f.depth is not None for f in fs], bool)
    arrays = dict(
        version=np.array(FEATURES_VERSION), features=np.array(fs[0].features if fs else ""),
        frames=frames, offsets=off, has_depth=has_depth,
        pts=np.concatenate([f.pts for f in fs]) if fs else np.zeros((0, 2), np.float32),
        desc=np.concatenate([f.desc for f in fs]) if fs else np.zeros((0, dim), np.uint8),
        depth=np.concatenate([f.depth if f.depth is not None else np.zeros(len(f), np.float32) for f in fs])
        if fs else np.zeros(0, np.float32))
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def _read_features(path, features: str) -> dict:
    from loop_closure.verification import ImageFeatures

    with np.load(path, allow_pickle=False) as z:
        if int(z["version"]) != FEATURES_VERSION or str(z["features"]) not in ("", features):
            raise ValueError(f"version {int(z['version'])} / {z['features']}, expected {FEATURES_VERSION} / {features}")
        frames, off, hd = z["frames"], z["offsets"], z["has_depth"]
        pts, desc, depth = z["pts"], z["desc"], z["depth"]
        if len(off) != len(frames) + 1 or off[-1] != len(pts) or len(desc) != len(pts) or len(depth) != len(pts):
            raise ValueError("inconsistent keypoint counts")
    return {int(r): ImageFeatures(pts[a:b], desc[a:b], depth[a:b] if hd[i] else None, features)
            for i, (r, a, b) in enumerate(zip(frames, off[:-1], off[1:]))}
