"""The bad-frame policy and FileDataset, the Dataset base of the file-based loaders."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from frontend.base import StereoRig
from slam.datasets.base import Dataset, Frame, GpsFix
from slam.datasets.common.files import BadFrameError
from slam.errors import DatasetError
from slam.geometry import Trajectory

log = logging.getLogger(__name__)


class BadFramePolicy(str, Enum):
    raise_ = "raise"
    skip = "skip"


def bad_frame_policy(value: str | BadFramePolicy) -> BadFramePolicy:
    try:
        return BadFramePolicy(value)
    except ValueError:
        raise DatasetError(f"on_bad_frame must be 'raise' or 'skip', got {value!r}") from None


@dataclass(frozen=True)
class SkippedFrame:
    """A frame left out under ``on_bad_frame="skip"``: its original frame number and file."""

    index: int
    path: Path
    reason: str


# ---------------------------------------------------------------- the dataset base


@dataclass
class FrameRecord:
    """What one frame needs to be loaded: its files by image name, and anything else by key."""

    number: int  # frame number in the source (file index), kept for reports
    timestamp: float
    files: dict[str, Path]
    extra: dict[str, Any] = field(default_factory=dict)


class FileDataset(Dataset):
    """A Dataset over a list of FrameRecords; subclasses implement ``_load(record) -> Frame`` pieces.

    gt: Trajectory with ``frame_ids`` = dataset indices of the frames that have a pose.
    """

    def __init__(self, name: str, condition: str, records: list[FrameRecord], rig: StereoRig | None,
                 on_bad_frame: str | BadFramePolicy = "raise", gt_poses: list[np.ndarray | None] | None = None,
                 check_files: bool = True) -> None:
        self.name = name
        self.condition = condition
        self.rig = rig
        self.policy = bad_frame_policy(on_bad_frame)
        self.skipped: list[SkippedFrame] = []
        keep = []
        for k, rec in enumerate(records):
            missing = [p for p in rec.files.values() if not p.is_file()] if check_files else []
            if missing:
                reason = "image file is missing"
                if self.policy is BadFramePolicy.raise_:
                    raise BadFrameError(missing[0], f"{reason} (frame {rec.number}; on_bad_frame='skip' "
                                                    "leaves such frames out)")
                self._skip(rec.number, missing[0], reason)
                continue
            keep.append(k)
        self._records = [records[k] for k in keep]
        self._gt_poses = None if gt_poses is None else [gt_poses[k] for k in keep]
        self._timestamps = np.array([r.timestamp for r in self._records], dtype=np.float64)
        self.gt = self._make_gt()

    def _skip(self, number: int, path: Path, reason: str) -> None:
        entry = SkippedFrame(number, Path(path), reason)
        if entry in self.skipped:  # iterating twice reports a bad frame once
            return
        log.warning("%s: skipping frame %d: %s: %s", self.name, number, path, reason)
        self.skipped.append(entry)

    def _make_gt(self) -> Trajectory | None:
        if self._gt_poses is None:
            return None
        ids = [i for i, T in enumerate(self._gt_poses) if T is not None]
        if not ids:
            return None
        return Trajectory(self._timestamps[ids], np.stack([self._gt_poses[i] for i in ids]), np.array(ids))

    def __len__(self) -> int:
        return len(self._records)

    @property
    def timestamps(self) -> np.ndarray:
        return self._timestamps.copy()

    def record(self, index: int) -> FrameRecord:
        return self._records[index]

    def __getitem__(self, index: int) -> Frame:
        if not -len(self) <= index < len(self):
            raise IndexError(f"{self.name}: frame {index} out of range (0..{len(self) - 1})")
        index = index % len(self)
        rec = self._records[index]
        images = self._load_images(rec)
        gt = None if self._gt_poses is None else self._gt_poses[index]
        return Frame(index, rec.timestamp, images, self._load_points(rec), self._gps_of(rec), gt)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            try:
                yield self[i]
            except BadFrameError as exc:
                if self.policy is BadFramePolicy.raise_:
                    raise
                self._skip(self._records[i].number, exc.path, exc.reason)

    @property
    def sensors(self) -> tuple[str, ...]:
        return tuple(self._records[0].files) if self._records else ()

    # subclass hooks
    def _load_images(self, rec: FrameRecord) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _load_points(self, rec: FrameRecord) -> np.ndarray | None:
        return None

    def _gps_of(self, rec: FrameRecord) -> GpsFix | None:
        return None


