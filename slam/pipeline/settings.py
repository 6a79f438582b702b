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

from frontend.base import information_from_sigmas
from slam.config import SlamConfig, apply_overrides, load_config, read_config_file, to_dict
from slam.fileio import atomic_write_text


@dataclass
class MappingParams:
    """The map of the reference: in-session loop closures and the place model."""

    loop_method: str = "single"  # recognizer that searches the reference against itself
    loop_exclude_frames: int = 50  # ignore candidates this close in time (they are odometry's job)
    loop_min_score: float = 0.0  # minimum recognizer confidence for a loop candidate
    # photometrically augmented copies of the reference images DeepSeqSLAM is fitted with (each
    # training window frame picks one of the copies; slam.vpr_run.reference_augmentation). None:
    # the descriptor's default, as slam vpr (slam.pipeline.recognition.default_augment)
    augment_copies: int | None = None
    # the odometry source the map is built with (None: the session's own, ``odometry.source``) and
    # its parameters: a survey map (stereo, LiDAR) once, then queries with whatever a vehicle
    # carries (mono, GPS) localize in it; the map folder is that source's (mapping.map_variant), so
    # a stereo session's map is reused, not rebuilt
    odometry: str | None = None
    odometry_params: dict[str, Any] = field(default_factory=dict)


@dataclass
class RelocalizationParams:
    """LOST -> TRACKING: when recent matches are trusted to join the session to the map.
    Metric settings left None are derived from the data's scale (slam.pipeline.scale.FACTORS)."""

    consistency_window: int = 8  # consecutive matches that must agree with odometry to (re)localize
    consistency_m: float | None = None  # rms residual of those matches after a rigid fit to odometry
    # fewer consistent matches relocalize when the newest is geometrically verified (0: off)
    consistency_window_verified: int = 0
    # geometry decides where the sensor allows (depth / stereo: verified metric poses): this many
    # verified matches in a row whose anchors agree (within consistency_m and
    # geometric_agreement_deg) relocalize on their own, as ORB-SLAM3 / RTAB-Map do; 0: off. A
    # handheld camera's matches span centimetres, never the span an appearance fit needs.
    geometric_relocalization: int = 3
    geometric_agreement_deg: float = 5.0
    # lost: a top-1 place that does not verify is followed by the next-best ones (at least
    # consistency_m apart), this many places verified in all (1: the top-1 only). Off by default:
    # in the town at 3 it cost 55 more verifications (+18 % localize time) for one that verified,
    # and on 7-Scenes (reversed) none of the next-best places verified (README)
    verify_candidates: int = 1
    # a weak pose prior at the anchoring frame: position-only matches along a straight road leave
    # the roll about the road unobservable; this keeps the system well posed without pulling it
    anchor_prior_rot_sigma_rad: float = 0.3
    anchor_prior_trans_sigma_m: float | None = None


@dataclass
class TrackingParams:
    """TRACKING: how a match becomes a constraint, and when the system claims a pose."""

    # a match is accepted when its place lies within max(gate_m, gate_sigmas x the estimate's
    # marginal position sigma) of the prediction: the gate widens with the drift
    gate_m: float | None = None
    gate_sigmas: float = 3.0
    # the backend's own chi2 test on top (none | chi2); off by default: with the backend of
    # this checkout an incremental update after a chi2 flush can report an indeterminate system
    place_gating: str = "none"
    min_score: float | None = None  # confidence gate of every match; None: place_recognition.min_score
    # an unverified match says "the query is at reference place r": its position (backend's
    # place_position_sigma_m) and, as "pose", also roughly its heading (same route, same direction).
    # none: only verified matches become constraints (agreeing unverified ones keep the session
    # tracking). auto: an unverified match is a "pose" constraint only once the camera has moved
    # appearance_spacing_m since the last one (their errors are one offset between views until
    # then; reacquire.MatchPolicy.skip_appearance). Measurements: docs/presets.md.
    appearance_constraint: str = "auto"  # auto | pose | position | none
    appearance_spacing_m: float | None = None  # auto: travel between appearance-only constraints
    appearance_rot_sigma_deg: float = 15.0
    # a frame with no accepted match is verified against the map place nearest to its predicted
    # pose (when that lies within gate_m): the map tracks the pose when the place recognizer or
    # the odometry fail (0: off; n: at most every n-th frame)
    track_map_every: int = 0
    # the system claims to be localized while tracking AND the marginal position sigma of the
    # current frame (iSAM2) is below this: during long odometry-only stretches it stops claiming
    claim_sigma_m: float | None = None
    claim_sigma_deg: float = 180.0  # ... and the marginal heading sigma (deg) below this
    # the query's own GPS fixes as absolute factors (auto | on | off), only on a map whose graph
    # was anchored to GPS (it lives in the GPS's frame); auto: when the odometry source is gps,
    # whose steps are differences of these same fixes: a session that keeps only the differences
    # has thrown away the absolute half of what the GPS measures; and when the source is scale-free
    # (mono): the fixes give its steps their metric scale (metric_scale.OnlineScale), and then their
    # absolute half too. Their sigma is backend.gps_sigma_m
    # at least (the fixes' errors are correlated over tens of seconds: worth less than reported)
    query_gps: str = "auto"


@dataclass
class VerificationParams:
    """Geometric verification of place matches (PnP with depth / stereo, essential matrix for mono)."""

    enabled: bool = True  # where images and calibration allow
    every: int = 5  # verify every n-th accepted match while tracking (each one loads the reference frame)
    # ... and every accepted match while the estimate's position sigma is above this share of
    # tracking.claim_sigma_m: there a verification decides whether the system can claim its pose
    # (an odometry that drifts metres a frame: GPS, a mono chain between fixes); 0: the cadence
    # alone. A priori half the claim sigma, not swept. Measured on the town (seed 0 / untuned seed
    # 1): mono night 0.770 / 0.984 -> 0.800 / 0.985 and 0.693 / 0.935 -> 0.750 / 0.946; GPS in a
    # stereo survey map 0.857 / 0.972 -> 0.861 / 0.982 at night. It needs the map poses' own
    # uncertainty on the verified constraints of a session with its own GPS (Localizer): without
    # it, in a map that is itself GPS, the extra verified poses pulled the fused track onto the
    # map's GPS errors (night 3.36 m, worse than the GPS alone, 3.35 m; with it 3.06 m)
    every_above_claim_share: float = 0.5
    # keyword arguments of loop_closure.verification.verify for the localization session's matches
    # (features, min_inliers, ratio, ransac_px, max_depth); the mapping session's loop closures
    # keep verify's defaults (a false loop bends the whole map)
    params: dict[str, Any] = field(default_factory=dict)
    # a verified pose farther than this from its reference view is implausible for the same route
    max_offset_m: float | None = None
    max_angle_deg: float | None = None  # None: how far the reference turns over max_offset_m (scale.turn_over_travel)
    sigma_m: float | None = None  # translation sigma of a verified relative-pose constraint
    sigma_deg: float = 3.0


@dataclass
class LossParams:
    """TRACKING -> LOST, and the edge of a failed odometry step."""

    after_odometry_failures: int = 10  # consecutive failed odometry steps -> lost
    after_rejections: int | None = 15  # consecutive self-consistent matches the estimate contradicts (None: never)
    after_distance_m: float | None = None  # travelled without any accepted constraint -> lost
    above_sigma_m: float | None = None  # marginal position sigma above this -> lost
    # lost by an unsure estimate (not by contradicting matches): carry it on by the odometry and its
    # covariance (slam.pipeline.dead_reckoning) and refuse relocalizations outside max(gate_m,
    # gate_sigmas x its sigma), until after_rejections refused anchors outweigh it
    keep_estimate: bool = True
    # The edge of a failed odometry step (the source's constant-velocity guess). Explicit sigmas
    # give the n-th failed step in a row n x these; left None, the step's sigma follows the
    # reference's measured gap errors (fallback_gap_*: the accumulated error bound after n guesses,
    # slam.pipeline.scale.constant_velocity_errors), so a gap in a turn is as unsure as turns are.
    fallback_rot_sigma_rad: float | None = None
    fallback_trans_sigma_m: float | None = None
    fallback_gap_rot_rad: list[float] | None = None  # (n,) accumulated bound after 1..n guesses
    fallback_gap_trans_m: list[float] | None = None


@dataclass
class EvaluationParams:
    place_tolerance_m: float | None = None  # a place match is correct when the frames' gt are this close
    # a place-truth file (.npy VPR-Bench rows, .npz GThard / GTsoft, .csv query,reference) for the
    # place metrics instead of the poses (`slam run --ground-truth`); never read by the loop
    ground_truth: str | None = None


@dataclass
class SessionParams:
    """The ``session:`` section: one group per part of the session."""

    mapping: MappingParams = field(default_factory=MappingParams)
    relocalization: RelocalizationParams = field(default_factory=RelocalizationParams)
    tracking: TrackingParams = field(default_factory=TrackingParams)
    verification: VerificationParams = field(default_factory=VerificationParams)
    loss: LossParams = field(default_factory=LossParams)
    evaluation: EvaluationParams = field(default_factory=EvaluationParams)
    # threads (BLAS, OpenMP, torch) in the per-frame loop; None: the libraries' defaults. Its work
    # is small matrix products where a second thread mostly spin-waits (docs/presets.md)
    loop_threads: int | None = 1
    # query frames read (rendered) ahead in a background thread while the loop works (0: none)
    prefetch_frames: int = 4
    # a recognizer without position input runs in a thread beside the frame's odometry
    parallel_recognizer: bool = True
    # the localizer (verification, the pose graph) takes frame k in its own thread while the
    # odometry goes on to the next frames (in frame order: the same decisions as one thread)
    parallel_localizer: bool = True
    max_frames: int | None = None  # use only the first N query frames (quick looks)
    dataset_options: dict[str, Any] = field(default_factory=dict)  # passed to both datasets' loaders
    preset: str | None = None  # the named preset applied under the config file (slam.pipeline.presets)


# where each key of the former flat ``session:`` section lives now (a flat key is an error that says so)
MOVED_KEYS: dict[str, str] = {
    f"{old}": f"{group}.{new}" for group, cls, renames in (
        ("mapping", MappingParams, {}), ("relocalization", RelocalizationParams, {}), ("tracking", TrackingParams, {}),
        ("verification", VerificationParams, {"verify": "enabled", "verify_every": "every", "verification": "params",
                                              "verify_max_offset_m": "max_offset_m", "verify_max_angle_deg": "max_angle_deg",
                                              "verified_sigma_m": "sigma_m", "verified_sigma_deg": "sigma_deg"}),
        ("loss", LossParams, {"lost_after_odometry_failures": "after_odometry_failures",
                              "lost_after_rejections": "after_rejections", "lost_after_distance_m": "after_distance_m",
                              "lost_above_sigma_m": "above_sigma_m"}),
        ("evaluation", EvaluationParams, {}))
    for old, new in [*((f, f) for f in cls.__dataclass_fields__ if f not in renames.values()), *renames.items()]
}


def set_fields(cfg: "EffectiveConfig", values: dict[str, Any]) -> "EffectiveConfig":
    """``cfg`` with the dotted ``session.*`` / ``backend.*`` (any depth) paths set to ``values``."""
    nested: dict[str, Any] = {}
    for path, v in values.items():
        *parents, leaf = path.split(".")
        d = nested
        for p in parents:
            d = d.setdefault(p, {})
        d[leaf] = v
    session = nested.pop("session", {})
    slam = apply_overrides(cfg.slam, nested, where="derived") if nested else cfg.slam
    return EffectiveConfig(slam, apply_overrides(cfg.session, session, where="derived.session") if session else cfg.session)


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
    g = s.loss
    r = _gap_sigma(g.fallback_rot_sigma_rad, g.fallback_gap_rot_rad, FALLBACK_ROT_SIGMA_RAD, n)
    t = _gap_sigma(g.fallback_trans_sigma_m, g.fallback_gap_trans_m, FALLBACK_TRANS_SIGMA_M, n)
    return information_from_sigmas(r, t)


def _merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _check_moved(session: dict[str, Any], where: str) -> None:
    """A key of the former flat ``session:`` section: a one-line error naming its new place."""
    from slam.errors import ConfigError

    groups = set(SessionParams.__dataclass_fields__)
    for key in session:
        if key in MOVED_KEYS and key not in groups:
            raise ConfigError(f"{where}: {key!r} is now session.{MOVED_KEYS[key]} (the session section is grouped: "
                              f"{', '.join(sorted(groups))})")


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
    _check_moved(session, f"{where}.session")
    params = apply_overrides(SessionParams(), session, where=f"{where}.session")
    params.preset = preset_name
    _check_session_config(cfg, params)
    return EffectiveConfig(cfg, params)


def _check_session_config(cfg: SlamConfig, params: "SessionParams") -> None:
    """The place-recognition method and the odometry source must be registered, and the loop's
    thread and prefetch counts valid: said here, before a map folder is named after them or built
    (a wrong method was a KeyError traceback at the training stage, loop_threads 0 a RuntimeError
    after the map)."""
    from frontend.registry import available_sources
    from loop_closure.registry import recognizers
    from slam.errors import ConfigError

    method = cfg.place_recognition.method
    if method not in recognizers():
        raise ConfigError(f"place_recognition.method {method!r} (config or --place-recognition) is not a method; choose from "
                          f"{', '.join(recognizers())}")
    # numbers that must be positive: said here, not after (or never, when they were taken as is)
    for what, value in (("backend.gps_sigma_m", cfg.backend.gps_sigma_m), ("training.lr", cfg.training.lr),
                        ("training.batch_size", cfg.training.batch_size)):
        if value is not None and not value > 0:
            raise ConfigError(f"{what}: expected a number > 0, got {value}")
    # counts the loop hands to thread pools: said here, not after the map is built
    if params.loop_threads is not None and params.loop_threads < 1:
        raise ConfigError(f"session.loop_threads: expected a number of threads >= 1 (or null), got {params.loop_threads}")
    if params.prefetch_frames < 0:
        raise ConfigError(f"session.prefetch_frames: expected a number of frames >= 0, got {params.prefetch_frames}")
    for what, src in (("odometry.source", cfg.odometry.source), ("session.mapping.odometry", params.mapping.odometry)):
        if src is not None and src not in available_sources():
            raise ConfigError(f"{what} {src!r} (config or command line) is not an odometry source; "
                              f"choose from {', '.join(available_sources())}")


__all__ = ["EffectiveConfig", "SessionParams", "MOVED_KEYS", "set_fields", "fallback_information", "load_session_config", "load_config"]
