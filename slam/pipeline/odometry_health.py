"""How well the odometry held up over a session: failed-step share, longest gap, distance moved.

A pure function of the per-step ``ok`` flags and relative poses, shared by the mapping session
(the reference chain) and the localization loop (the query's steps), so ``metrics.json``, the
report and the warning line all read one value.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np

log = logging.getLogger(__name__)

# Above this share of failed steps the session warns: the fused result then rests on the
# fallback's constant-velocity guesses and on the map, not on the odometry source.
WARN_FAILED_SHARE = 0.2
# A step at most this far from identity (metres, and rotation-matrix entries) is "no motion".
# Far below any sensor's noise floor: a vehicle standing still still moves by its noise, while a
# source that never initialised (e.g. stereo VO that finds no depth) reports exact identities.
FROZEN_STEP_M = 1e-9


@dataclass(frozen=True)
class OdometryHealth:
    """Summary of a session's odometry steps (the first frame, which has no step, is left out)."""

    steps: int
    failed_steps: int
    failed_share: float
    longest_failed_run: int
    path_length_m: float
    frozen: bool  # no step moved at all: the source produced nothing usable
    warning: str | None

    def to_metrics(self, prefix: str = "odometry_") -> dict:
        return {f"{prefix}{k}": v for k, v in asdict(self).items()}


def odometry_health(ok: np.ndarray, rel: np.ndarray, source: str = "odometry") -> OdometryHealth:
    """ok: (N,) bool per frame (ok[0] is the first frame, not a step); rel: (N, 4, 4) T_{k-1}_k."""
    ok = np.asarray(ok, bool)[1:]
    rel = np.asarray(rel, np.float64)[1:]
    n = len(ok)
    failed = int((~ok).sum())
    run = longest = 0
    for good in ok:
        run = 0 if good else run + 1
        longest = max(longest, run)
    moves = np.linalg.norm(rel[:, :3, 3], axis=1) if n else np.zeros(0)
    rot = np.abs(rel[:, :3, :3] - np.eye(3)).max(axis=(1, 2)) if n else np.zeros(0)
    frozen = bool(n) and bool(np.all(moves <= FROZEN_STEP_M) and np.all(rot <= FROZEN_STEP_M))
    share = failed / n if n else 0.0
    warning = None
    if frozen:
        warning = (f"{source} odometry never moved: all {n} steps are identity ({failed} failed); the trajectory "
                   "comes from place matches alone")
    elif share > WARN_FAILED_SHARE:
        warning = (f"{source} odometry failed on {failed} of {n} steps ({100 * share:.0f} %, longest gap {longest} "
                   f"steps); those steps are constant-velocity guesses")
    return OdometryHealth(n, failed, round(share, 4), longest, float(moves.sum()), frozen, warning)


def report_health(h: OdometryHealth, what: str) -> None:
    """One warning line when the odometry is failing, one info line otherwise."""
    if h.warning:
        log.warning("%s: %s", what, h.warning)
    else:
        log.info("%s: odometry failed on %d of %d steps", what, h.failed_steps, h.steps)
