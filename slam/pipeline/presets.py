"""Named presets: config overrides per dataset family, applied under the user's --config and flags.

They size the sessions to the data (the generated town at a resolution and network size that map,
train and localize within a few minutes on two CPU cores; Nordland's 64x32 frames). The preset's
name and the effective config are saved with every result, so nothing is hidden.
"""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    # The embedded default: 256x192 renders (stereo VO works, a frame renders in ~0.08 s) and
    # SeqSLAM, because DeepSeqSLAM trained on the day traversal does not transfer to night here
    # (measured: 5 % of night frames within 5 m vs SeqSLAM's 63 %; see the pipeline report).
    # ``--place-recognition deepseqslam`` trains it (128-unit LSTM, 15 epochs) and runs it.
    "synthetic": {
        "session": {"dataset_options": {"width": 256, "height": 192}},
        "place_recognition": {"method": "seqslam"},
        "training": {"epochs": 15, "params": {"hidden": 128}},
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
