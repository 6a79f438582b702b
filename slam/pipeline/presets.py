"""Named presets: config overrides per dataset family, applied under the user's --config and flags.

They size the sessions to the data (the generated town at a resolution and network size that map,
train and localize within a few minutes on two CPU cores; Nordland's 64x32 frames). The preset's
name and the effective config are saved with every result, so nothing is hidden.
"""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    # The embedded default (the generated town). Measurements behind each key: docs/presets.md.
    "synthetic": {
        # the fixes share a bias over ~30 s: worth less than reported. The town is flat and its cameras
        # level (tilt exactly 0 in its ground truth); 2 deg is what a real road's grade allows
        "backend": {"gps_sigma_m": 6.0, "level_sigma_deg": 2.0},
        "session": {
            "dataset_options": {"width": 256, "height": 192},  # stereo VO works, ~0.08 s a render
            "relocalization": {
                "consistency_window": 16,  # wrong matches come in confident, consistent runs of up to 13
                "consistency_window_verified": 8,  # a verified match vouches for a shorter run
            },
            "mapping": {"augment_copies": 0},  # each copy renders the reference again (+45 s cold)
            "loss": {"after_odometry_failures": 30},  # the growing sigmas, not a count, say when a gap is a loss
            "tracking": {
                "claim_sigma_deg": 9.0,  # a gap in a corner is a heading error first
                "track_map_every": 1,  # the map carries the pose through VO gaps
            },
            "verification": {"every": 10,
                             "params": {"features": "sift", "min_inliers": 13, "ratio": 0.8}},  # ORB confirms 2 of 56 at night
        },
        "descriptor": {"params": {"width": 128, "height": 96, "patch": 8}},  # the night needs the finer thumbnail
        "place_recognition": {"method": "deepseqslam", "positions": "none"},  # positions add nothing here
    },
    # Nordland: 3,576 places of 64x32 frames, ~240 m apart (docs/presets.md).
    "nordland": {
        "backend": {"place_position_sigma_m": 150.0},  # a match is good to +-1 place (240 m)
        "session": {
            # no depth sensor: the gates state the place spacing instead of the 3 x spacing guess
            "relocalization": {"consistency_m": 300.0},
            "loss": {"after_distance_m": 50000.0, "above_sigma_m": 3000.0,
                     "after_rejections": None},  # GPS odometry never drifts: contradictions are aliasing
            "evaluation": {"place_tolerance_m": 500.0},
            # every season's fixes are the one summer track, which is also the ground truth: fused,
            # they would score the track, not the session's place recognition
            "tracking": {"gate_m": 1000.0, "claim_sigma_m": 250.0, "query_gps": "off"},
        },
        # the query's odometry is derived from the one summer track that is also the ground truth
        "place_recognition": {"positions": "none"},
    },
}


def preset_for(spec: str) -> tuple[str | None, dict[str, Any]]:
    """(preset name, overrides) for a sequence spec (by its loader), or (None, {})."""
    from slam.datasets.registry import resolve_spec

    try:
        loader = resolve_spec(spec).loader.name
    except Exception:  # noqa: BLE001 - an unknown sequence is reported later, where it is opened
        return None, {}
    return (loader, PRESETS[loader]) if loader in PRESETS else (None, {})
