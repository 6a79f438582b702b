"""The session's own parameters (the ``session:`` section of a config file) beside ``SlamConfig``.

``SlamConfig`` (slam/config.py) has one section per component; what only the sessions use (loop
closure gating, relocalization state machine, evaluation tolerances) lives here, in the same YAML
file under ``session:``, and is saved with the effective config.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from slam.config import SlamConfig, apply_overrides, load_config, read_config_file, to_dict
from slam.fileio import atomic_write_text


@dataclass
class SessionParams:
    # --- mapping: in-session loop closures ---------------------------------------------------
    loop_method: str = "single"  # recognizer that searches the reference against itself
    loop_exclude_frames: int = 50  # ignore candidates this close in time (they are odometry's job)
    loop_min_score: float = 0.0  # minimum recognizer confidence for a loop candidate
    # --- mapping: the place model ----------------------------------------------------------------
    # photometrically augmented copies of the reference images DeepSeqSLAM is fitted with (each
    # training window frame picks one of the copies; slam.vpr_run.reference_augmentation)
    augment_copies: int = 0
    # --- localization: gating of place matches -------------------------------------------------
    consistency_window: int = 8  # consecutive matches that must agree with odometry to (re)localize
    # Metric settings left None are derived from the data's scale (slam.pipeline.scale.FACTORS)
    consistency_m: float | None = None  # rms residual of those matches after a rigid fit to odometry
    # fewer consistent matches relocalize when the newest is geometrically verified (0: off)
    consistency_window_verified: int = 0
    # geometry decides where the sensor allows (depth / stereo: verified metric poses): this many
    # verified matches in a row whose anchors agree (within consistency_m and
    # geometric_agreement_deg) relocalize on their own, as ORB-SLAM3 / RTAB-Map do; 0: off. A
    # handheld camera's matches span centimetres, never the span an appearance fit needs.
    geometric_relocalization: int = 3
    geometric_agreement_deg: float = 5.0
    # while tracking, a match is accepted when its place lies within max(gate_m, gate_sigmas x the
    # estimate's marginal position sigma) of the prediction: the gate widens with the drift
    gate_m: float | None = None
    gate_sigmas: float = 3.0
    # the backend's own chi2 test on top (none | chi2); off by default: with the backend of
    # this checkout an incremental update after a chi2 flush can report an indeterminate system
    place_gating: str = "none"
    min_score: float | None = None  # confidence gate; None: place_recognition.min_score
    # a weak pose prior at the anchoring frame: position-only matches along a straight road leave
    # the roll about the road unobservable; this keeps the system well posed without pulling it
    anchor_prior_rot_sigma_rad: float = 0.3
    anchor_prior_trans_sigma_m: float | None = None
    # an unverified match says "the query is at reference place r": its position (backend's
    # place_position_sigma_m) and, as "pose", also roughly its heading (same route, same direction;
    # appearance changes with the viewing direction), which keeps the heading from drifting
    # none: only verified matches become constraints (agreeing unverified ones keep the session
    # tracking): for a handheld camera, whose matched reference views lie ~0.6 m away in a
    # kitchen, place-level constraints pull a 4 cm odometry off by decimetres (7-Scenes halves:
    # fused ATE 0.36 m with pose, 0.08 m with none). auto: an unverified match is a "pose"
    # constraint only once the camera has moved appearance_spacing_m since the last one (their errors are the same offset between views until then; reacquire._skip_appearance)
    appearance_constraint: str = "auto"  # auto | pose | position | none
    appearance_spacing_m: float | None = None  # auto: travel between appearance-only constraints
    appearance_rot_sigma_deg: float = 15.0
    verify_every: int = 5  # verify every n-th accepted match (each one loads the reference frame)
    verify: bool = True  # geometric verification where images and calibration allow
    # keyword arguments of loop_closure.verification.verify for the localization session's matches
    # (features, min_inliers, ratio, ransac_px, max_depth); the mapping session's loop closures
    # keep verify's defaults (a false loop bends the whole map, a false match while tracking is
    # also gated by the estimate)
    verification: dict[str, Any] = field(default_factory=dict)
    # a verified pose farther than this from its reference view is implausible for the same route
    verify_max_offset_m: float | None = None
    verify_max_angle_deg: float = 15.0
    # while tracking, a frame with no accepted match is verified against the map place nearest to
    # its predicted pose (when that lies within gate_m): the map tracks the pose when the place
    # recognizer or the odometry fail (0: off; n: at most every n-th frame)
    track_map_every: int = 0
    verified_sigma_m: float | None = None  # translation sigma of a verified relative-pose constraint
    verified_sigma_deg: float = 3.0
    # the system claims to be localized while tracking AND the marginal position sigma of the
    # current frame (iSAM2) is below this: during long odometry-only stretches it stops claiming
    claim_sigma_m: float | None = None
    claim_sigma_deg: float = 180.0  # ... and the marginal heading sigma (deg) below this
    # --- tracking loss --------------------------------------------------------------------------
    lost_after_odometry_failures: int = 10  # consecutive failed odometry steps -> lost
    # consecutive self-consistent matches the estimate contradicts -> lost (None: never)
    lost_after_rejections: int | None = 15
    lost_after_distance_m: float | None = None  # travelled without any accepted constraint -> lost
    lost_above_sigma_m: float | None = None  # marginal position sigma above this -> lost
    # The edge of a failed odometry step (the source's constant-velocity guess). Explicit sigmas
    # give the n-th failed step in a row n x these; left None, the step's sigma follows the
    # reference's measured gap errors (fallback_gap_*: the accumulated error bound after n guesses,
    # slam.pipeline.scale.constant_velocity_errors), so a gap in a turn is as unsure as turns are.
    fallback_rot_sigma_rad: float | None = None
    fallback_trans_sigma_m: float | None = None
    fallback_gap_rot_rad: list[float] | None = None  # (n,) accumulated bound after 1..n guesses
    fallback_gap_trans_m: list[float] | None = None
    # --- compute ---------------------------------------------------------------------------------
    # threads (BLAS, OpenMP, torch) in the per-frame loop; None: the libraries' defaults. Its work
    # is small matrix products where a second thread mostly spin-waits: one DeepSeqSLAM query
    # (2048 units) took 1.3-1.6 s wall / 0.82-1.03 s CPU with the default 2 threads and 0.41-0.58 s
    # / 0.28-0.30 s with 1, on the shared 2-core machine
    loop_threads: int | None = 1
    # --- evaluation -------------------------------------------------------------------------------
    place_tolerance_m: float | None = None  # a place match is correct when the frames' gt are this close
    max_frames: int | None = None  # use only the first N query frames (quick looks)
    dataset_options: dict[str, Any] = field(default_factory=dict)  # passed to both datasets' loaders
    preset: str | None = None  # the named preset applied under the config file (slam.pipeline.presets)


@dataclass
class EffectiveConfig:
    """What a session runs with: the components' config and the session's parameters."""

    slam: SlamConfig
    session: SessionParams

    def to_yaml(self) -> str:
        import yaml

        return yaml.safe_dump({**to_dict(self.slam), "session": to_dict(self.session)}, sort_keys=False)

    def save(self, path: Path | str) -> Path:
        return atomic_write_text(path, self.to_yaml())


# Without explicit sigmas or a measured gap model (a bare Localizer): the former defaults.
FALLBACK_ROT_SIGMA_RAD = 0.05
FALLBACK_TRANS_SIGMA_M = 1.5


def extend_bound(bound: list[float], n: int) -> list[float]:
    """An accumulated error bound (bound[i]: after i + 1 guesses) taken to ``n`` entries: past its
    end it keeps its last growth (linear extrapolation; from 0 for a single entry)."""
    g = list(bound)
    while len(g) < n:
        g.append(g[-1] + (g[-1] - (g[-2] if len(g) > 1 else 0.0)))
    return g


def _gap_sigma(explicit: float | None, gap: list[float] | None, default: float, n: int) -> float:
    """Sigma of the n-th failed step in a row: n x ``explicit``; else the growth of the measured
    accumulated bound ``gap`` (its variance increment, so the chain of n steps sums to gap[n-1];
    extrapolated linearly past its end; at least gap[0]); else n x ``default``."""
    if explicit is not None:
        return n * float(explicit)
    if gap:
        g = extend_bound(gap, n)  # past the measured gaps: the bound keeps its last growth
        prev = g[n - 2] if n >= 2 else 0.0
        # never surer than the first guess: a bound that stops growing (rotation errors saturate
        # at pi for a source whose guesses are wild) must not make a guessed step near-rigid
        return float(max(np.sqrt(max(g[n - 1] ** 2 - prev**2, 0.0)), g[0]))
    return n * default


def fallback_information(s: SessionParams, n: int) -> np.ndarray:
    """(6, 6) information of the n-th (n >= 1) failed odometry step in a row (see SessionParams)."""
    n = max(1, int(n))
    r = _gap_sigma(s.fallback_rot_sigma_rad, s.fallback_gap_rot_rad, FALLBACK_ROT_SIGMA_RAD, n)
    t = _gap_sigma(s.fallback_trans_sigma_m, s.fallback_gap_trans_m, FALLBACK_TRANS_SIGMA_M, n)
    return np.diag([r**-2] * 3 + [t**-2] * 3)


def _merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_session_config(path: Path | str | None, overrides: dict[str, Any] | None = None,
                        preset: dict[str, Any] | None = None, preset_name: str | None = None) -> EffectiveConfig:
    """Defaults, then ``preset``, then the YAML file (component sections + ``session:``), then
    ``overrides`` (the command-line flags)."""
    data: dict[str, Any] = read_config_file(path) if path is not None else {}
    data = _merge(preset or {}, dict(data))
    session = data.pop("session", {}) or {}
    where = str(path) if path is not None else "config"
    cfg = apply_overrides(SlamConfig(), data, where=where)
    overrides = dict(overrides or {})
    session = _merge(session, overrides.pop("session", {}) or {})
    cfg = apply_overrides(cfg, overrides, where="command line")
    params = apply_overrides(SessionParams(), session, where=f"{where}.session")
    params.preset = preset_name
    return EffectiveConfig(cfg, params)


__all__ = ["EffectiveConfig", "SessionParams", "fallback_information", "load_session_config", "load_config"]
