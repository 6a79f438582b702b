"""Relocalization metrics of a localization session against ground truth in the map frame.

A frame is *correctly relocalized* when the pose the system reported for it (at that time, in the
map frame) lies within a translation radius and a rotation radius of its ground truth. Over all
frames of the session:

- ``reloc_recall``    = correct frames / frames with ground truth (a frame the system does not
  claim counts as a miss, so time spent lost lowers the recall);
- ``reloc_precision`` = correct frames / frames with ground truth the system claims localized (a
  claim without a reported pose is a wrong claim);

Frames without ground truth (NaN poses, e.g. an INS gap) cannot be judged: they are left out of
both denominators (``frames_with_ground_truth``), not counted as misses.
- ``time_to_first_reloc_frames`` = index of the first frame that is claimed and correct (None if
  never).

The main radius defaults to 5 m / 10 deg (a session passes its own, in the data's scale); others
are reported beside it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from slam.errors import EvaluationError
from slam.geometry import inverse, rotation_angle

DEFAULT_RADIUS = (5.0, 10.0)
OTHER_RADII: tuple[tuple[float, float], ...] = ((0.3, 15.0), (1.0, 5.0), (2.0, 5.0), (10.0, 20.0))  # 0.3 m / 15 deg: indoors


@dataclass(frozen=True)
class RadiusResult:
    """Recall / precision at one (metres, degrees) radius."""

    trans_m: float
    rot_deg: float
    correct: int
    recall: float
    precision: float
    time_to_first_reloc_frames: int | None

    @property
    def key(self) -> str:
        return f"{self.trans_m:g}m_{self.rot_deg:g}deg"


@dataclass
class RelocMetrics:
    """Relocalization figures; ``to_json`` gives the public metrics.json keys."""

    frames: int
    frames_with_ground_truth: int  # the recall's denominator
    claimed: int  # claimed frames that have ground truth (the precision's denominator)
    reloc_recall: float
    reloc_precision: float
    time_to_first_reloc_frames: int | None
    time_to_first_claim_frames: int | None
    trans_errors_m: np.ndarray = field(repr=False)  # (N,) per-frame translation error (nan: no pose)
    rot_errors_deg: np.ndarray = field(repr=False)  # (N,) per-frame rotation error
    radii: list[RadiusResult] = field(default_factory=list)

    def to_json(self) -> dict:
        out: dict = {
            "reloc_recall": self.reloc_recall,
            "reloc_precision": self.reloc_precision,
            "time_to_first_reloc_frames": self.time_to_first_reloc_frames,
            "time_to_first_claim_frames": self.time_to_first_claim_frames,
            "reloc_claimed_frames": self.claimed,
            "reloc_frames_with_ground_truth": self.frames_with_ground_truth,
            "reloc_radius": f"{self.radii[0].trans_m:g} m / {self.radii[0].rot_deg:g} deg",
        }
        out["reloc_at_radius"] = {r.key: {k: v for k, v in asdict(r).items()} for r in self.radii}
        return out


def pose_errors(est: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation (m) and rotation (deg) errors of est vs gt, both (N, 4, 4); NaN poses give NaN."""
    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if est.shape != gt.shape or est.ndim != 3 or est.shape[1:] != (4, 4):
        raise EvaluationError(f"pose stacks must both be (N, 4, 4), got {est.shape} and {gt.shape}")
    t = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)
    valid = np.all(np.isfinite(est.reshape(len(est), -1)), axis=1)
    r = np.full(len(est), np.nan)
    if valid.any():
        r[valid] = np.degrees(rotation_angle(inverse(gt[valid]) @ est[valid]))
    t[~valid] = np.nan
    return t, r


def _radius(claimed: np.ndarray, t: np.ndarray, r: np.ndarray, tm: float, rd: float, n: int) -> RadiusResult:
    """claimed: the claims on frames with ground truth; n: the frames with ground truth."""
    with np.errstate(invalid="ignore"):
        ok = claimed & (t <= tm) & (r <= rd)
    c = int(ok.sum())
    first = int(np.argmax(ok)) if ok.any() else None
    return RadiusResult(tm, rd, c, c / n if n else 0.0, c / int(claimed.sum()) if claimed.any() else 0.0, first)


def evaluate_relocalization(
    est_poses: np.ndarray,
    claimed: np.ndarray,
    gt_poses: np.ndarray,
    radius: tuple[float, float] = DEFAULT_RADIUS,
    other_radii: tuple[tuple[float, float], ...] = OTHER_RADII,
) -> RelocMetrics:
    """Score per-frame online estimates.

    est_poses: (N, 4, 4) the pose reported for each frame in the map frame (NaN where none).
    claimed: (N,) bool, whether the system claimed to be localized at that frame.
    gt_poses: (N, 4, 4) ground truth of each frame, expressed in the map frame (NaN where none:
      such a frame is not judged).
    """
    claimed = np.asarray(claimed, dtype=bool).reshape(-1)
    if len(claimed) != len(est_poses):
        raise EvaluationError(f"{len(claimed)} claim flags for {len(est_poses)} poses")
    t, r = pose_errors(est_poses, gt_poses)
    gt = np.asarray(gt_poses, dtype=np.float64)
    has_gt = np.all(np.isfinite(gt.reshape(len(gt), -1)), axis=1)
    first_claim = int(np.argmax(claimed)) if claimed.any() else None  # the system's claim, judged or not
    # A claim without a pose has NaN errors: in the precision's denominator, never correct.
    claimed = claimed & has_gt
    n = int(has_gt.sum())
    main = _radius(claimed, t, r, *radius, n)
    radii = [main] + [_radius(claimed, t, r, tm, rd, n) for tm, rd in other_radii if (tm, rd) != tuple(radius)]
    return RelocMetrics(
        frames=len(claimed),
        frames_with_ground_truth=n,
        claimed=int(claimed.sum()),
        reloc_recall=main.recall,
        reloc_precision=main.precision,
        time_to_first_reloc_frames=main.time_to_first_reloc_frames,
        time_to_first_claim_frames=first_claim,
        trans_errors_m=t,
        rot_errors_deg=r,
        radii=radii,
    )
