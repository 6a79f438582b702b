"""Named presets: config overrides per dataset family, applied under the user's --config and flags.

They size the sessions to the data (the generated town at a resolution and network size that map,
train and localize within a few minutes on two CPU cores; Nordland's 64x32 frames). The preset's
name and the effective config are saved with every result, so nothing is hidden.
"""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    # The embedded default: 256x192 renders (stereo VO works, a frame renders in ~0.08 s) and
    # DeepSeqSLAM with the imprinted recipe (0 gradient epochs), sized for day -> night here.
    # Measured night-in-day recall@1 within 5 m (gt positions, ds 10; SeqSLAM on the 64x32
    # patchnorm default: 0.73): the Nordland-sized network (64x32, 128 units, whiten auto = 32)
    # 0.06; 512 units, k 128: 0.48; 1024 units, k 256: 0.56; 64x48 thumbnails, 2048 units, k 256:
    # 0.68; 128x96 thumbnails (patch 8), 2048 units, k 256, integrator_init 0.1: 0.73 (2560 units
    # 0.74). Every frame of a window needs its own k dims of the hidden state (hidden >= ds x k),
    # and the night needs the finer thumbnail. The positions input adds nothing here (0.74 with
    # relative positions), so it is off. End to end (slam run) its wrong matches are confident and
    # locally consistent (wrong at softmax ~1), so relocalizing needs 16 agreeing matches, not 8:
    # fused ATE 59.8 m -> 2.1 m (odometry alone 90.8 m), reloc recall 0.79 at precision 0.98.
    "synthetic": {
        "session": {"dataset_options": {"width": 256, "height": 192}, "consistency_window": 16},
        "descriptor": {"params": {"width": 128, "height": 96, "patch": 8}},
        "place_recognition": {"method": "deepseqslam", "positions": "none",
                              "params": {"whiten": 256, "integrator_init": 0.1}},
        "training": {"epochs": 0, "params": {"hidden": 2048}},
    },
    # 3,576 places of 64x32 frames, ~240 m apart (every 10th second of the video): a smaller LSTM
    # than the paper's 512 units, fewer epochs; the session's metric gates sized to the place
    # spacing (a match can only be as good as +-1 place = +-240 m).
    "nordland": {
        "backend": {"place_position_sigma_m": 150.0},
        "session": {"consistency_m": 300.0, "gate_m": 1000.0, "lost_after_distance_m": 50000.0,
                    "lost_after_rejections": 100000,
                    "claim_sigma_m": 250.0, "place_tolerance_m": 500.0},
        "training": {"epochs": 5, "params": {"hidden": 128}},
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
