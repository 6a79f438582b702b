"""Loop closures while mapping the generated town: the revisits the map finds are true places,
and wrong loop closures injected into the map's pose graph are rejected (the robust kernel leaves
them unsatisfied and the map does not move)."""

from __future__ import annotations

import numpy as np
import pytest

from slam.pipeline.adapters import per_frame_gt
from slam.pipeline.mapping import MAP_STAGES, MapBuilder
from slam.pipeline.presets import preset_for
from slam.pipeline.scale import resolve_scale
from slam.pipeline.settings import load_session_config
from slam.pipeline.stages import stage_fingerprints


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    root = tmp_path_factory.mktemp("loops")
    name, preset = preset_for("synthetic-day")
    cfg = load_session_config(None, {"output": {"root": str(root)}, "training": {"epochs": 0},
                                     "session": {"dataset_options": {"width": 128, "height": 96}}}, preset, name)
    b = MapBuilder("synthetic-day", cfg, root / "map", None)
    chain, D = b.frames()
    b.cfg, _ = resolve_scale(b.cfg, b.scale(chain))
    b.fp = stage_fingerprints(MAP_STAGES, b.cfg, b.inputs)  # as MapBuilder.run: on the scale-resolved config
    loops = b.loops(chain, D)
    poses = b.graph(chain, loops)
    gt = per_frame_gt(b.ds, len(poses))
    return b, chain, loops, poses, gt


@pytest.mark.timeout(900)
def test_the_loops_found_while_mapping_are_true_revisits(mapped):
    b, _, loops, poses, gt = mapped
    assert len(loops) >= 3  # the town's route drives streets again
    tol = b.cfg.session.evaluation.place_tolerance_m
    for lc in loops:
        i, j = lc["i"], lc["j"]
        assert i - j > b.cfg.session.mapping.loop_exclude_frames
        assert np.linalg.norm(gt[i, :3, 3] - gt[j, :3, 3]) <= tol, lc  # the same place, not a look-alike
    assert sum(lc["verified"] for lc in loops) >= 1


@pytest.mark.timeout(900)
def test_injected_false_loops_are_rejected_by_the_map_graph(mapped):
    b, chain, loops, poses, gt = mapped
    rng = np.random.default_rng(3)
    n = len(poses)
    fakes = []
    while len(fakes) < 4:  # verified-looking closures between places >= 100 m apart
        i, j = sorted(rng.integers(0, n, 2))[::-1]
        if i - j > 60 and np.linalg.norm(gt[i, :3, 3] - gt[j, :3, 3]) > 100.0:
            fakes.append({"i": int(i), "j": int(j), "score": 1.0, "T_i_j": np.eye(4).tolist(), "verified": True})
    (b.dir / "graph_poses.npy").unlink()
    with_fakes = b.graph(chain, loops + fakes)
    moved = np.linalg.norm(with_fakes[:, :3, 3] - poses[:, :3, 3], axis=1)
    assert np.max(moved) < 1.0, np.max(moved)  # the map did not bend towards the wrong places
    assert b.stages.info("graph")["loops"] == len(loops) + len(fakes)
    for f in fakes:  # each wrong closure is left unsatisfied (down-weighted by the robust kernel), not half-met
        assert np.linalg.norm(with_fakes[f["i"], :3, 3] - with_fakes[f["j"], :3, 3]) > 90.0, f
    for lc in loops:  # while the true ones still hold
        assert np.linalg.norm(with_fakes[lc["i"], :3, 3] - with_fakes[lc["j"], :3, 3]) <= b.cfg.session.evaluation.place_tolerance_m
