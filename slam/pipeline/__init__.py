"""Mapping and localization sessions: the application that composes frontend, loop_closure and
backend (``slam map`` and ``slam run`` are thin wrappers over ``build_map`` and ``run_session``).

Modules: adapters (Frame -> wing inputs), odometry, recognition (descriptors, recognizers),
mapping (the mapping session's stages), loops (in-session loop closures), placemodel, mapfile,
localization (per-frame loop + relocalization state machine), relocalize (anchor fit), run
(the localization session), results (evaluation), outputs / plots (files), settings, stages.
"""

from slam.pipeline.mapping import MapBuildResult, build_map, default_map_dir
from slam.pipeline.run import SessionResult, reference_for, run_session
from slam.pipeline.settings import EffectiveConfig, SessionParams, load_session_config

__all__ = [
    "EffectiveConfig",
    "MapBuildResult",
    "SessionParams",
    "SessionResult",
    "build_map",
    "default_map_dir",
    "load_session_config",
    "reference_for",
    "run_session",
]
