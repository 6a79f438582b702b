"""The Dataset / Frame contract that every loader implements."""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from frontend.base import StereoRig
from slam.geometry import Trajectory


@dataclass
class GpsFix:
    """A GPS fix: position (3,) in a local metric frame (east, north, up) in metres, sigma (3,)."""

    timestamp: float
    position: np.ndarray
    sigma: np.ndarray
    latlon: tuple[float, float] | None = None


@dataclass
class Frame:
    """One time step of a traversal.

    images: sensor name (``left``, ``right``, ``rgb``, ``depth``) -> array: (H, W) uint8 grey or
      (H, W, 3) uint8 **RGB** (every loader converts OpenCV's BGR: the descriptors, verification and
      the viewer read RGB); depth is float32 metres.
    points: (N, 3) float64 cloud in the sensor (left camera unless said otherwise) frame.
    gt_pose: (4, 4) ground-truth pose of the reference (left) camera, T_world_leftcam, when known
      (``rig.T_body_left`` relates it to the vehicle body).
    """

    index: int
    timestamp: float
    images: dict[str, np.ndarray] = field(default_factory=dict)
    points: np.ndarray | None = None
    gps: GpsFix | None = None
    gt_pose: np.ndarray | None = None


class Dataset(abc.ABC):
    """A traversal: indexable frames with lazily loaded images.

    name: sequence name (e.g. ``synthetic-night``); condition: ``day``, ``night``, ``summer`` ...
    rig: the calibration the frontend needs, or None for image-only sets.
    gt: ground-truth trajectory of the left camera (T_world_leftcam, like ``Frame.gt_pose``) or None;
      ``rig.T_body_left`` turns it into the body's (``slam.pipeline.adapters.per_frame_gt`` does).
    """

    name: str = ""
    condition: str = ""
    rig: StereoRig | None = None
    gt: Trajectory | None = None

    @abc.abstractmethod
    def __len__(self) -> int: ...

    @abc.abstractmethod
    def __getitem__(self, index: int) -> Frame: ...

    @property
    @abc.abstractmethod
    def timestamps(self) -> np.ndarray:
        """(N,) float64 seconds, without loading any image."""

    def read(self, index: int, sensors: tuple[str, ...] | None = None) -> Frame:
        """Frame ``index`` with at least the images named in ``sensors`` (None: everything, as
        ``self[index]``). A loader that can skip the others (a renderer, a decoder) overrides it:
        a reference frame read for verification needs one image and its depth, not the stereo
        partner or the LiDAR scan."""
        return self[index]

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def gps_track(self) -> list[GpsFix]:
        """All GPS fixes of the traversal (empty when it has none)."""
        return []

    @property
    def sensors(self) -> tuple[str, ...]:
        """Names of the images each frame carries."""
        return ()
