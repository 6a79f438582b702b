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

    def __init__(self, rig: StereoRig, params: dict, depth: bool = True) -> None:
        self.rig = rig
        self.params = dict(params)
        self.depth = depth

    @staticmethod
    def for_dataset(dataset: Dataset, params: dict | None = None, depth: bool = True) -> "Verifier | None":
        """A verifier when the dataset has a calibrated camera; None otherwise (e.g. Nordland's
        uncalibrated 64x32 frames): matches then stay appearance-only. ``params``: keyword
        arguments of ``loop_closure.verification.verify`` (default: its own defaults). ``depth``
        False: the session's sensor is one camera (monocular odometry): the frames' depth images
        are not its data, so matches verify by the essential matrix (rotation, no metric pose)."""
        if dataset.rig is None:
            return None
        return Verifier(dataset.rig, params or {}, depth)

    def _depth(self, frame: Frame) -> np.ndarray | None:
        d = frame.images.get(MAP_DEPTH)  # the map's own structure (MapStructure), on a reference frame
        if d is None and self.depth:
            d = frame.images.get("depth")
        if d is None:
            return None
        d = np.asarray(d)
        # float depth is metres (the Frame contract); integer depth is in rig.depth_scale units
        return d.astype(np.float64) if d.dtype.kind == "f" else d.astype(np.float64) / self.rig.depth_scale

    def verify(self, query: Frame, ref: Frame) -> Verification | None:
        """None: rejected. Otherwise a Verification (metric pose when a depth image exists)."""
        from loop_closure.verification import verify

        name = place_image_name(query)
        if name is None or name not in ref.images:
            return None
        try:
            res = verify(query.images[name], ref.images[name], self.rig.left.K,
                         ref_depth=self._depth(ref), query_depth=self._depth(query), **self.params)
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
    depth: farther, KLT loses a forward-moving camera's points)."""

    def __init__(self, ref, map_poses: np.ndarray, rig: StereoRig, params: dict, baseline_m: float,
                 cache: int = 64) -> None:
        self.ref, self.P, self.rig, self.baseline_m = ref, np.asarray(map_poses, np.float64), rig, float(baseline_m)
        self.params = {k: v for k, v in params.items() if k in ("features",)}
        self._cache: dict[int, np.ndarray] = {}  # reference frame -> its map depth
        self._size = cache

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
        if r not in self._cache:
            depth = np.zeros(np.asarray(f.images[name]).shape[:2])
            B = self.rig.T_body_left
            for j in self._partners(int(r)):  # the union of both sides' points (KLT keeps a side's share)
                T_other = inverse(self.P[j] @ B) @ (self.P[r] @ B)  # camera r -> camera j
                d, _ = triangulated_depth(f.images[name], self.ref(j).images[name], self.rig.left.K, T_other, **self.params)
                depth = np.where(depth > 0, depth, d)
            if len(self._cache) >= self._size:
                self._cache.pop(next(iter(self._cache)))
            self._cache[int(r)] = depth
        images[MAP_DEPTH] = self._cache[int(r)]
        return replace(f, images=images)
