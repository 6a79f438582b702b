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
        d = frame.images.get("depth") if self.depth else None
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
