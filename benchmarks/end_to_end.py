"""End-to-end sessions: mapping + localization, cold (fresh results root) and warm (map reused).

    python benchmarks/end_to_end.py --json                      # synthetic-night in synthetic-day
    python benchmarks/end_to_end.py --query synthetic-snow --method deepseqslam --json
    python benchmarks/end_to_end.py --frames 300 --json         # the short pair of the test suite
    python benchmarks/end_to_end.py --grid --json               # night/snow/rain x every odometry source
    python benchmarks/end_to_end.py --grid --map-odometry stereo --sources mono,gps --json  # in one survey map

Prints one JSON object per run: the metrics.json keys that matter plus wall times. ``--grid``
runs one warm row per (condition, odometry source) on the day map (each source's map is built
once, on its first row, and kept beside the others); targets there: reloc recall >= 0.9 at
precision >= 0.99 (mono 0.7 at 0.95) and fused ATE <= 0.5 x odometry-only.

Default mode (no ``--grid``): cold, warm, and warm again without the threads beside the loop
(``session.prefetch_frames: 0``, ``parallel_recognizer: false``, ``parallel_localizer: false``: the baseline of the overlap,
measured in the same run), then
their ratios. Targets (the
embedded default, 2 CPU cores): cold run within 180 s; fused ATE <= 0.5 x odometry-only ATE;
relocalization recall >= 0.9 at precision >= 0.99 (a goal, reported, not asserted).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

KEYS = ("ate_rmse_m", "ate_rmse_odometry_only_m", "reloc_recall", "reloc_precision", "pr_auc",
        "time_to_first_reloc_frames", "frames", "seconds", "fps", "map_seconds", "total_seconds",
        "place_recognition", "odometry", "descriptor", "ds", "position_input", "relocalizations", "tracking_losses",
        "relocalizations_refused_by_dead_reckoning",
        "map_tracking_constraints", "verified_matches", "odometry_failed_share", "odometry_warning")
CONDITIONS = ("night", "snow", "rain")
SOURCES = ("stereo", "mono", "rgbd", "kiss-icp", "gps")


def run(query: str, ref: str | None, method: str | None, frames: int | None, root: Path, label: str,
        odometry: str | None = None, seed: int | None = None, session: dict | None = None) -> dict:
    from slam.pipeline import load_session_config, run_session
    from slam.pipeline.presets import preset_for

    name, preset = preset_for(query)
    over: dict = {"output": {"root": str(root), "plots": False, "report": False}}
    if method:
        over["place_recognition"] = {"method": method}
    opts = {k: v for k, v in (("frames", frames), ("seed", seed)) if v is not None}
    over["session"] = dict(session or {})
    if opts:  # seed: another town (same route rules, other streets), for numbers nothing was tuned on
        over["session"]["dataset_options"] = opts
    if odometry:
        over["odometry"] = {"source": odometry}
    cfg = load_session_config(None, over, preset, name)
    from slam.errors import SessionStoppedError

    t0 = time.perf_counter()
    try:
        metrics = run_session(query, ref, cfg, output=root / f"run-{label}").metrics
    except SessionStoppedError:  # the frames before the stop were evaluated and written: report them
        metrics = json.loads((root / f"run-{label}" / "metrics.json").read_text())
    out = {"run": label, "query": query, "seed": seed, "odometry_source": odometry or cfg.slam.odometry.source,
           "map_odometry_source": metrics.get("map_odometry"),
           "reference": metrics.get("reference"), "wall_s": round(time.perf_counter() - t0, 2), "stopped": metrics.get("stopped")}
    out.update({k: metrics.get(k) for k in KEYS})
    st = metrics.get("stage_seconds") or {}
    out["session_seconds"] = st.get("session")
    out["localize_ms_per_frame"] = {k: v.get("ms_per_call") for k, v in (st.get("localize") or {}).items() if "ms_per_call" in v}
    out["beside_the_loop"] = st.get("localize, beside the loop")
    a, b = out["ate_rmse_m"], out["ate_rmse_odometry_only_m"]
    out["fused_over_odometry"] = None if a is None or not b else round(a / b, 4)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--query", default="synthetic-night")
    ap.add_argument("--map", default=None)
    ap.add_argument("--method", default=None, help="place recognition method (default: the preset's)")
    ap.add_argument("--frames", type=int, default=None, help="use only the first N frames of both traversals")
    ap.add_argument("--odometry", default=None, help="odometry source (default: the preset's)")
    ap.add_argument("--grid", action="store_true", help="one row per (condition, odometry source) on the day map")
    ap.add_argument("--conditions", default=",".join(CONDITIONS), help="--grid: comma-separated query conditions")
    ap.add_argument("--sources", default=",".join(SOURCES), help="--grid: comma-separated odometry sources")
    ap.add_argument("--seed", type=int, default=None, help="town seed of both traversals (default: the dataset's 0)")
    ap.add_argument("--map-odometry", default=None,
                    help="build the map with this source (session.mapping.odometry; default: each row's own), "
                         "e.g. stereo: every source localizes in one survey map")
    ap.add_argument("--root", type=Path, default=None, help="results root to use and keep (default: a temporary one)")
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    args = ap.parse_args()

    def show(r: dict) -> None:
        print(json.dumps(r) if args.json else "\n".join(f"{k:>28}: {v}" for k, v in r.items()) + "\n", flush=True)

    with tempfile.TemporaryDirectory(prefix="e2e-bench-") as tmp:
        root = args.root or Path(tmp)
        if args.grid:
            sess = {"mapping": {"odometry": args.map_odometry}} if args.map_odometry else None
            tag = f"-on-{args.map_odometry}-map" if args.map_odometry else ""
            for src in args.sources.split(","):
                for cond in args.conditions.split(","):
                    show(run(f"synthetic-{cond}", args.map, args.method, args.frames, root, f"{cond}-{src}{tag}", src,
                             args.seed, sess))
            return 0
        rows = {}
        # the same warm session without the threads beside the loop: the baseline of the overlap, same run
        for label, sess in (("cold", None), ("warm", None),
                            ("warm-no-threads", {"prefetch_frames": 0, "parallel_recognizer": False,
                                                "parallel_localizer": False})):
            rows[label] = run(args.query, args.map, args.method, args.frames, root, label, args.odometry, args.seed, sess)
            show(rows[label])
        show({"run": "ratios", "warm_over_cold_wall": round(rows["warm"]["wall_s"] / rows["cold"]["wall_s"], 3),
              "threads_over_no_threads_localize": round(rows["warm"]["seconds"] / rows["warm-no-threads"]["seconds"], 3),
              "threads_over_no_threads_wall": round(rows["warm"]["wall_s"] / rows["warm-no-threads"]["wall_s"], 3)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
