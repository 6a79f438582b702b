"""Accuracy and speed of the odometry sources on real and synthetic sequences.

    python benchmarks/odometry.py --json            # one JSON object per (sequence, source)
    python benchmarks/odometry.py --only stereo     # just one source

Pairs whose loader or data is missing print {"status": "skipped", "reason": ...}. Targets
(2 CPU cores): KITTI snippet stereo ATE <= 0.6 m at >= 10 fps; 7-Scenes rgbd ATE <= 0.15 m.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / ".." / "shared" / "data"

# (sequence, source, params, target ATE [m] or None, frames: None = all). The synthetic world is
# rendered on the fly (~0.2 s a frame), so its runs take the first 200 frames (~550 m).
PAIRS = [
    (f"kitti:{DATA / 'kitti-snippet-1'}", "stereo", {}, 0.6, None),
    (f"kitti:{DATA / 'kitti-snippet-1'}", "mono", {}, None, None),
    (f"7scenes:{DATA / '7scenes-redkitchen'}", "rgbd", {}, 0.15, None),
    (f"7scenes:{DATA / '7scenes-redkitchen'}", "mono", {}, None, None),
    (f"7scenes:{DATA / '7scenes-redkitchen'}", "kiss-icp", {}, None, None),
    ("synthetic-day", "stereo", {}, None, 200),
    ("synthetic-day", "kiss-icp", {}, None, 200),
]


def run_pair(spec: str, source: str, params: dict, target: float | None, max_frames: int | None) -> dict:
    from slam.datasets.registry import open_sequence
    from slam.errors import SlamError
    from slam.odometry_run import run_odometry

    row: dict = {"sequence": spec.split(":")[0] + (":" + Path(spec.split(":", 1)[1]).name if ":" in spec else ""),
                 "source": source}
    try:
        ds = open_sequence(spec)
    except SlamError as exc:
        return {**row, "status": "skipped", "reason": str(exc)}
    idx = list(range(len(ds)))[:max_frames] if max_frames else None
    cpu0 = time.process_time()
    try:
        res = run_odometry(ds, source, params, None, idx)
    except SlamError as exc:
        return {**row, "status": "skipped", "reason": str(exc)}
    cpu = time.process_time() - cpu0
    # fps: wall clock (frame loading included; depends on the machine's load); cpu_fps: frames per
    # CPU second of this process (all threads), a load-independent lower bound for an idle machine.
    row.update(status="ok", frames=res.frames, frames_ok=res.frames_ok, fps=round(res.fps, 2),
               cpu_fps=round(res.frames / max(cpu, 1e-9), 2), align=res.align)
    if res.metrics is not None:
        m = res.metrics
        row.update(ate_rmse_m=round(m["ate_rmse_m"], 4), ate_max_m=round(m["ate_max_m"], 4),
                   rpe_trans_rmse_m=round(m["rpe_trans_rmse_m"], 4), rpe_rot_rmse_deg=round(m["rpe_rot_rmse_deg"], 4),
                   scale=round(m["scale"], 4), path_length_m=round(m["path_length_m"], 2))
        if target is not None:
            row.update(target_ate_m=target, meets_target=bool(m["ate_rmse_m"] <= target))
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="one JSON object per line (default: a table)")
    ap.add_argument("--only", help="run only this source")
    ap.add_argument("--sequence", help="run only sequences containing this text")
    ap.add_argument("--max-frames", type=int, default=None, help="cap the frames per sequence")
    a = ap.parse_args(argv)
    for spec, source, params, target, frames in PAIRS:
        if (a.only and source != a.only) or (a.sequence and a.sequence not in spec):
            continue
        cap = min(c for c in (frames, a.max_frames) if c is not None) if (frames or a.max_frames) else None
        row = run_pair(spec, source, params, target, cap)
        if a.json:
            print(json.dumps(row), flush=True)
        else:
            keys = ("sequence", "source", "status", "frames_ok", "frames", "ate_rmse_m", "rpe_trans_rmse_m", "fps")
            print("  ".join(f"{k}={row.get(k, '-')}" for k in keys), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
