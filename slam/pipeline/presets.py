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
    #
    # Failed odometry steps (the tracker's constant-velocity guess) get sigmas from the day map's
    # own motion (slam.pipeline.scale.constant_velocity_errors), no longer 0.15 m / 0.01 rad x n
    # measured on the night query. GPS: the town's fixes (2.1 m reported) share a 1.5 m
    # bias correlated over ~30 s (30 fixes), so as independent measurements they are worth less
    # than reported (up to 2.1 x sqrt(30) ~ 10 m); how much less depends on what else holds the
    # map. Map rmse vs ground truth, GPS floor 3 / 6 / 10 m (growing fallbacks): the whole route
    # (7 loop closures) 1.83 / 1.56 / 1.41 m, its first 300 frames at 192x144 (no loop) 1.71 /
    # 2.04 / 2.94 m; 6 m serves both (the old map: 1.91 m, max 4.67 m; now 1.56 m, max 3.74 m).
    # With growing fallbacks the marginal sigmas say when a tracking gap has made the estimate
    # unsure, so a gap is no loss before 30 failures; the heading sigma gates the claim too (9
    # deg: a 13-frame gap in a corner left 55 deg of heading error at 3-6 m position sigma).
    # Verification: night vs day, ORB (verify's default) confirms 2 of 56 true places; SIFT with
    # ratio 0.8 and 13 PnP inliers 41% of them and 0 of 33 confidently wrong matches (essential-
    # matrix-only confirmations, and PnP poses more than 5 m / 15 deg away, are not trusted:
    # those were the false ones). That allows relocalizing on 8 agreeing matches when one of them
    # is verified (the first 16 agreeing ones came at frame 44, the verified 8 at frame 30;
    # a wrong run of 13 agreeing matches at frames 10-22 has no verified one), and tracking the
    # map: a frame without an accepted match is verified against the map place nearest to its
    # estimate (28 constraints, through the night's odometry gaps). Replayed on the same inputs:
    # reloc recall / precision 0.789 / 0.984 -> 0.909 / 0.998, fused ATE 2.13 -> 1.82 m.
    "synthetic": {
        "backend": {"gps_sigma_m": 6.0},
        "session": {"dataset_options": {"width": 256, "height": 192}, "consistency_window": 16,
                    "lost_after_odometry_failures": 30, "claim_sigma_deg": 9.0,
                    "verification": {"features": "sift", "min_inliers": 13, "ratio": 0.8},
                    "consistency_window_verified": 8, "track_map_every": 1, "verify_every": 10},
        "descriptor": {"params": {"width": 128, "height": 96, "patch": 8}},
        "place_recognition": {"method": "deepseqslam", "positions": "none",
                              "params": {"whiten": 256, "integrator_init": 0.1}},
        "training": {"epochs": 0, "params": {"hidden": 2048}},
    },
    # 3,576 places of 64x32 frames, ~240 m apart (every 10th second of the video). DeepSeqSLAM
    # with the recipe of benchmarks/nordland.py (RECIPE): 512 units, whitening auto (k 64 at ds
    # 10), imprinted head with 0 gradient epochs, 8 photometrically augmented reference copies;
    # winter in summer, positions none, ds 10: AUC 0.47 there (the old 128 units / 5 epochs
    # recipe gave the session a PR-AUC of 0.036 and no correct relocalization). The session's
    # metric gates are sized to the place spacing (a match is only as good as +-1 place = +-240 m).
    "nordland": {
        "backend": {"place_position_sigma_m": 150.0},
        "session": {"consistency_m": 300.0, "gate_m": 1000.0, "lost_after_distance_m": 50000.0,
                    "lost_after_rejections": 100000, "lost_above_sigma_m": 3000.0,
                    "claim_sigma_m": 250.0, "place_tolerance_m": 500.0, "augment_copies": 8},
        "place_recognition": {"method": "deepseqslam", "positions": "none", "params": {"whiten": "auto"}},
        "training": {"epochs": 0, "lr": 2e-3, "batch_size": 256, "params": {"hidden": 512}},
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
