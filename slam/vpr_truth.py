"""What decides whether a `slam vpr` match is correct, first that applies:

1. ``--ground-truth FILE`` (slam.evaluation.ground_truth): the file's hard / soft matrices;
2. frame-aligned datasets of equal length (``frame_aligned``, e.g. Nordland): true reference
   index = query index, correct within ``tolerance`` frames (or ``max_distance_m`` metres);
3. positions (gt poses or GPS) in both: the nearest reference position, same tolerance;
4. none: the run writes the matches and no accuracy metrics.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.errors import ConfigError, DatasetError, EvaluationError
from slam.evaluation.ground_truth import PlaceTruth

NO_TRUTH = "none"


@dataclass(frozen=True)
class VprTruth:
    """label: what metrics.json records under ``ground_truth`` ("none" without truth);
    gt_idx: (M,) true reference index per query, -1 unknown (the score-matrix plot's line);
    rxy, qxy: (N, 2) / (M, 2) positions where they decided (or ``--max-distance`` needs them);
    table: a truth file's matrices, cropped to the frames used; note: why there is none."""

    label: str
    gt_idx: np.ndarray
    rxy: np.ndarray | None = None
    qxy: np.ndarray | None = None
    table: PlaceTruth | None = None
    note: str = ""

    @property
    def available(self) -> bool:
        return self.label != NO_TRUTH

    def has_truth(self, max_distance_m: float | None) -> np.ndarray:
        """(M,) bool: the queries that have a true reference to find (the recalls' denominator)."""
        if self.table is not None:
            return self.table.hard.any(axis=1)
        if max_distance_m is not None and self.rxy is not None and self.qxy is not None:
            from slam.evaluation.place import nearest_within

            return nearest_within(self.qxy, self.rxy, max_distance_m)[1]
        return np.asarray(self.gt_idx) >= 0

    def correct(self, ref_idx: np.ndarray, tolerance: int, max_distance_m: float | None) -> np.ndarray | None:
        """ref_idx: (M, k) matches -> (M, k) bool, or None without truth."""
        from slam.evaluation.place import correct_by_distance, correct_by_frames

        if self.table is not None:
            return self.table.correct(ref_idx)
        if max_distance_m is not None:
            if self.rxy is None or self.qxy is None:
                raise EvaluationError("--max-distance needs positions in both traversals")
            return correct_by_distance(ref_idx, self.qxy, self.rxy, max_distance_m)
        if not self.available:
            return None
        return correct_by_frames(ref_idx, self.gt_idx, tolerance)


def select_truth(ref, query, n_ref: int, n_query: int, truth_file: str | None, tolerance: int | None,
                 max_distance_m: float | None) -> VprTruth:
    """The truth of the first n_query query / n_ref reference frames (see the module doc)."""
    from slam.evaluation.ground_truth import read_place_truth
    from slam.evaluation.place import gt_index_from_positions
    from slam.positions import dataset_xy

    if truth_file is not None:
        if tolerance is not None or max_distance_m is not None:
            raise ConfigError("--ground-truth decides correctness itself; drop --tolerance / --max-distance")
        table = read_place_truth(Path(truth_file), len(query), len(ref)).crop(n_query, n_ref)
        return VprTruth(table.label, table.first_hard(), table=table)
    aligned = getattr(ref, "frame_aligned", False) and getattr(query, "frame_aligned", False)
    if aligned and len(ref) == len(query):
        rxy = qxy = None
        if max_distance_m is not None:
            rxy, qxy = dataset_xy(ref)[:n_ref], dataset_xy(query)[:n_query]
        gt = np.arange(n_query, dtype=np.int64)
        gt[gt >= n_ref] = -1
        return VprTruth("frame-aligned (true reference index = query index)", gt, rxy, qxy)
    try:
        rxy, qxy = dataset_xy(ref)[:n_ref], dataset_xy(query)[:n_query]
    except DatasetError as exc:
        if max_distance_m is not None:
            raise EvaluationError(f"--max-distance needs positions in both traversals: {exc}") from None
        # Anyone's image folders: no truth is a normal case, not an error (the matches still help).
        note = f"not frame-aligned and no positions ({exc}); give --ground-truth FILE for accuracy metrics"
        return VprTruth(NO_TRUTH, np.full(n_query, -1, dtype=np.int64), note=note)
    return VprTruth("nearest reference ground-truth position", gt_index_from_positions(qxy, rxy), rxy, qxy)
