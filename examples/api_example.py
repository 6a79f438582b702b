"""The libraries without the CLI: odometry, place recognition and the pose graph by hand on 40
frames of the generated town (a rain traversal localized against a day one), then a whole
localization session (night in the map of day) in a few lines.

    python examples/api_example.py [OUTPUT_DIR]      # ~40 s on 2 CPU cores
"""

import sys
from pathlib import Path

import numpy as np

from backend.graph import PoseGraph
from backend.types import NodeKey, PlaceConstraint
from frontend.registry import create_source
from loop_closure.base import best_matches
from loop_closure.descriptors import create_descriptor
from loop_closure.single import SingleFrame
from slam.datasets.registry import open_sequence
from slam.pipeline.presets import preset_for
from slam.pipeline.run import run_session
from slam.pipeline.settings import load_session_config

FRAMES = 40  # of the generated town, ~80 m of its route
VO_SIZE = {"width": 256, "height": 192}  # stereo VO drifts ~1 % here, ~10 % at 128 x 96
SESSION = {"frames": 60, "width": 128, "height": 96}  # small and fast; relocalizes after ~40 frames


def odometry(ds, graph: PoseGraph, session: int) -> np.ndarray:
    """Stereo VO over ``ds`` into ``graph`` as session ``session``; (N, 4, 4) chained poses."""
    vo = create_source("stereo", ds.rig)
    poses = [np.eye(4)]
    for k in range(len(ds)):
        f = ds[k]
        step = vo.step(f.timestamp, f.images, f.points)
        if k == 0:
            graph.add_node(NodeKey(session, 0), poses[0])
            continue
        poses.append(poses[-1] @ step.T_prev_curr)
        graph.add_node(NodeKey(session, k), poses[-1])
        # a failed step carries no information: the graph keeps the chain with a weak factor
        graph.add_odometry(NodeKey(session, k - 1), NodeKey(session, k), step.T_prev_curr, step.information)
    return np.array(poses)


def by_hand() -> dict:
    # 1. two traversals of the same route
    day = open_sequence("synthetic-day", frames=FRAMES, **VO_SIZE)
    rain = open_sequence("synthetic-rain", frames=FRAMES, **VO_SIZE)
    # 2. odometry: the day is the map (session 0), the rain a session of its own frame (1)
    graph = PoseGraph()
    odometry(day, graph, 0)
    graph.add_session_anchor(1)
    rain_local = odometry(rain, graph, 1)
    graph.update()
    map_poses = graph.trajectory(0).poses
    # 3. place recognition: single-frame retrieval of patch-normalised thumbnails, rain against day
    desc = create_descriptor("patchnorm")
    D_day = np.stack([desc.compute(day[k].images["left"]) for k in range(len(day))])
    D_rain = np.stack([desc.compute(rain[k].images["left"]) for k in range(len(rain))])
    rec = SingleFrame()
    rec.fit(D_day)
    matches = best_matches(rec.match(D_rain))  # (query, reference, score) per rain frame
    # 4. backend: join the rain where its most confident match says (appearance gives no relative
    #    pose: assume the camera stood where the map's did), then every match as a robust
    #    position-only factor; the less confident half is left out (past the map's end the
    #    rain still names a place, with a low score)
    matches = [m for m in matches if m.score >= np.median([m.score for m in matches])]
    best = max(matches, key=lambda m: m.score)
    graph.anchor_session(1, map_poses[best.ref_idx] @ np.linalg.inv(rain_local[best.query_idx]))
    graph.update()
    anchored = graph.trajectory(1).poses
    for m in matches:
        graph.add_place_constraint(PlaceConstraint(NodeKey(1, m.query_idx), NodeKey(0, m.ref_idx),
                                                   position_sigma_m=2.0, score=m.score))
    graph.update()
    fused = graph.trajectory(1).poses
    # the map frame is the day's first camera: the rain's ground truth in it
    gt = np.linalg.inv(day.gt.poses[0]) @ rain.gt.poses
    err = {name: float(np.linalg.norm(T[:, :3, 3] - gt[:, :3, 3], axis=1).mean())
           for name, T in (("odometry", anchored), ("fused", fused))}
    return {"map_poses": len(map_poses), "rain_poses": len(fused), "matches": len(matches),
            "rain_error_odometry_m": round(err["odometry"], 2), "rain_error_fused_m": round(err["fused"], 2)}


def session(out: Path) -> dict:
    # the same town, localized end to end: map of synthetic-day built (or reused), night localized
    name, preset = preset_for("synthetic-night")
    cfg = load_session_config(None, {"output": {"root": str(out)}, "session": {"dataset_options": SESSION}},
                              preset, name)
    res = run_session("synthetic-night", None, cfg, output=out / "run")
    return res.metrics


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("results/api-example")
    hand = by_hand()
    print("by hand:", hand)
    metrics = session(out)
    keys = ("frames", "relocalizations", "time_to_first_claim_frames", "ate_rmse_m", "pr_auc", "fps")
    print("session:", {k: metrics[k] for k in keys}, "results in", out / "run")
