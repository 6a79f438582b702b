"""Backend benchmark: a real g2o pose graph, and KITTI 00 with drifting odometry and false loops.

    python benchmarks/backend.py --json            # one JSON object per line
    python benchmarks/backend.py --stride 1        # all 4541 KITTI 00 poses (slower, ~4x)

(1) ../shared/data/posegraphs/parking-garage.g2o: batch Levenberg-Marquardt and incremental iSAM2
    (vertices fed in order, each with the edges to earlier vertices, one update per vertex).
(2) ../shared/data/trajectories/KITTI_00_gt.txt, every ``stride``-th pose: odometry = true relative
    poses with seeded Gaussian noise (its information matches the noise); true loop closures from
    ground-truth proximity (< 5 m, > 100 frames apart, one query every 5 frames, nearest earlier
    pose) measured with noise; false ones are random pairs > 50 m apart that claim "same place"
    with the SAME confident information (what a wrong place match looks like), as 0 / 10 / 30 % of
    all loops. Everything is fed incrementally to iSAM2 (one update per pose). ATE: RMSE after SE(3)
    alignment (slam.evaluation, i.e. evo). Extra variants (DCS, chi2 gating, batch GNC) are
    reported beside the required keys.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from backend.g2o_io import read_g2o, to_gtsam, to_posegraph  # noqa: E402
from backend.graph import PoseGraph  # noqa: E402
from backend.types import NodeKey, PlaceConstraint, PoseGraphParams, RobustKernel  # noqa: E402

ODO_SIGMA = (0.002, 0.05)  # rad, m per step and axis
LOOP_SIGMA = (0.01, 0.1)
CAUCHY = 3.0  # the default PlaceConstraint kernel scale (see backend.types)
DCS_PHI = 10.0  # DCS with 3.0 let the graph drift to 10.9 m ATE here (stride 2), 10 and 100 both work


def info(sig) -> np.ndarray:
    return np.diag([sig[0] ** -2] * 3 + [sig[1] ** -2] * 3)


def perturb(T: np.ndarray, rng, sig) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    N = np.eye(4)
    N[:3, :3] = Rotation.from_rotvec(rng.normal(0, sig[0], 3)).as_matrix()
    N[:3, 3] = rng.normal(0, sig[1], 3)
    return T @ N


# ---------------------------------------------------------------- (1) g2o
def bench_g2o(path: Path) -> dict:
    g = read_g2o(path)
    graph, values = to_gtsam(g)
    pg = to_posegraph(g)
    lm = pg.optimize_batch("lm")
    # incremental: vertex k arrives with its edges to vertices <= k
    by_last: dict[int, list] = {}
    for e in g.edges:
        by_last.setdefault(max(e.i, e.j), []).append(e)
    inc = PoseGraph()
    t_updates = 0.0
    t0 = time.perf_counter()
    for n, (v, T) in enumerate(zip(g.ids, g.poses)):
        key = NodeKey(0, int(v))
        if n == 0:
            inc.add_prior(key, T, np.eye(6), fixed=True)
        else:
            inc.add_node(key, T)  # the file's initial guess, as a batch solver would start from
        for e in by_last.get(int(v), []):
            inc.add_odometry(NodeKey(0, e.i), NodeKey(0, e.j), e.T_i_j, e.information)
        t_updates += inc.update().seconds
    isam_total = time.perf_counter() - t0
    import gtsam

    est = gtsam.Values()
    for v in g.ids:
        est.insert(int(v), gtsam.Pose3(inc.pose(NodeKey(0, int(v)))))
    return {
        "benchmark": "g2o-parking-garage",
        "vertices": len(g.ids),
        "edges": len(g.edges),
        "g2o_initial_error": lm.initial_error,
        "g2o_final_error": lm.final_error,
        "g2o_lm_iterations": lm.iterations,
        "g2o_lm_seconds": round(lm.seconds, 3),
        "g2o_isam2_final_error": float(graph.error(est)),
        "g2o_isam2_seconds": round(t_updates, 3),
        "g2o_isam2_total_seconds": round(isam_total, 3),
        "g2o_isam2_iterations": len(g.ids),
    }


# ---------------------------------------------------------------- (2) KITTI 00
def make_problem(gt_path: Path, stride: int, seed: int):
    from slam.trajectory_io import read_kitti

    gt = read_kitti(gt_path)
    P = gt.poses[::stride].copy()
    # the file keeps 7 digits: re-orthonormalise, or products of 2000 relative poses drift off SO(3)
    U, _, Vt = np.linalg.svd(P[:, :3, :3])
    P[:, :3, :3] = U @ Vt
    ts = gt.timestamps[::stride]
    rng = np.random.default_rng(seed)
    odo = [perturb(np.linalg.inv(P[k - 1]) @ P[k], rng, ODO_SIGMA) for k in range(1, len(P))]
    pos = P[:, :3, 3]
    gap = max(1, 100 // stride)
    true = []
    for j in range(gap + 1, len(P), max(1, 5 // stride)):
        d = np.linalg.norm(pos[: j - gap] - pos[j], axis=1)
        if d.min() < 5.0:
            i = int(np.argmin(d))
            true.append((i, j, perturb(np.linalg.inv(P[i]) @ P[j], rng, LOOP_SIGMA)))
    false_pool = []
    while len(false_pool) < 3 * len(true):
        i, j = sorted(int(x) for x in rng.integers(0, len(P), 2))
        if j - i > gap and np.linalg.norm(pos[i] - pos[j]) > 50.0:
            false_pool.append((i, j, perturb(np.eye(4), rng, (LOOP_SIGMA[0], 1.0))))
    return P, ts, odo, true, false_pool


def with_false(true, false_pool, frac: float):
    n = int(round(frac / (1 - frac) * len(true)))  # frac of ALL loops are false
    return true + false_pool[:n]


def run_incremental(
    P, odo, loops, kernel: RobustKernel, params: PoseGraphParams | None = None, batch: str | None = None, kparam: float = CAUCHY
):
    g = PoseGraph(params)
    by_j: dict[int, list] = {}
    for n, (i, j, T) in enumerate(loops):
        by_j.setdefault(j, []).append((n, i, T))
    g.add_prior(NodeKey(0, 0), P[0], np.eye(6), fixed=True)
    times, accepted = [], np.zeros(len(loops), dtype=bool)
    oi, li = info(ODO_SIGMA), info(LOOP_SIGMA)
    for k in range(1, len(P)):
        g.add_odometry(NodeKey(0, k - 1), NodeKey(0, k), odo[k - 1], oi)
        for n, i, T in by_j.get(k, []):
            accepted[n] = g.add_place_constraint(PlaceConstraint(NodeKey(0, i), NodeKey(0, k), T, li, kernel=kernel, kernel_param=kparam))
        if batch is None:
            times.append(g.update().seconds)
    stats = g.optimize_batch(batch) if batch else None
    return g.trajectory(0).poses, np.array(times), accepted, stats


def ate(est: np.ndarray, P: np.ndarray, ts: np.ndarray) -> float:
    from slam.evaluation.trajectory import evaluate_trajectory
    from slam.geometry import Trajectory

    return round(evaluate_trajectory(Trajectory(ts, est), Trajectory(ts, P), align="se3", by_index=True).metrics.ate_rmse_m, 3)


def bench_kitti(gt_path: Path, stride: int, seed: int, extras: bool) -> dict:
    t_start = time.perf_counter()
    P, ts, odo, true, false_pool = make_problem(gt_path, stride, seed)
    dead = [P[0]]
    for T in odo:
        dead.append(dead[-1] @ T)
    out = {
        "benchmark": "kitti00-loops",
        "poses": len(P),
        "stride": stride,
        "true_loops": len(true),
        "odometry_sigma_rad_m": ODO_SIGMA,
        "loop_sigma_rad_m": LOOP_SIGMA,
        "kernel": f"cauchy({CAUCHY})",
        "ate_odometry_m": ate(np.array(dead), P, ts),
    }
    for frac in (0.0, 0.1, 0.3):
        est, times, _, _ = run_incremental(P, odo, with_false(true, false_pool, frac), RobustKernel.cauchy)
        out[f"ate_robust_{int(frac * 100)}_m"] = ate(est, P, ts)
        if frac == 0.3:
            out["isam2_update_ms_median"] = round(float(np.median(times)) * 1e3, 3)
            out["isam2_update_ms_max"] = round(float(np.max(times)) * 1e3, 3)
            out["isam2_update_ms_mean"] = round(float(np.mean(times)) * 1e3, 3)
    loops30 = with_false(true, false_pool, 0.3)
    out["false_loops_30"] = len(loops30) - len(true)
    est, _, _, _ = run_incremental(P, odo, loops30, RobustKernel.none)
    out["ate_nonrobust_30_m"] = ate(est, P, ts)
    if extras:
        est, _, _, _ = run_incremental(P, odo, loops30, RobustKernel.dcs, kparam=DCS_PHI)
        out[f"ate_dcs{DCS_PHI:g}_30_m"] = ate(est, P, ts)
        est, _, acc, _ = run_incremental(P, odo, loops30, RobustKernel.cauchy, PoseGraphParams(place_gating="chi2"))
        out["ate_chi2gated_cauchy_30_m"] = ate(est, P, ts)
        est, _, _, _ = run_incremental(P, odo, loops30, RobustKernel.none, PoseGraphParams(place_gating="chi2"))
        out["ate_chi2gated_nonrobust_30_m"] = ate(est, P, ts)
        out["chi2gated_accepted_true_30"] = int(acc[: len(true)].sum())
        out["chi2gated_accepted_false_30"] = int(acc[len(true) :].sum())
        est, _, _, st = run_incremental(P, odo, loops30, RobustKernel.none, batch="gnc")
        out["ate_gnc_batch_30_m"] = ate(est, P, ts)
        out["gnc_rejected_30"] = len(st.outliers)
        out["gnc_seconds"] = round(st.seconds, 2)
    out["seconds"] = round(time.perf_counter() - t_start, 1)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object per line (the default output)")
    ap.add_argument("--data", type=Path, default=REPO / ".." / "shared" / "data", help="the shared data folder")
    ap.add_argument("--stride", type=int, default=2, help="use every stride-th KITTI 00 pose (default 2: 2271 poses)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-extras", action="store_true", help="skip the DCS / chi2-gating / GNC variants")
    args = ap.parse_args(argv)
    g2o = args.data / "posegraphs" / "parking-garage.g2o"
    kitti = args.data / "trajectories" / "KITTI_00_gt.txt"
    for p in (g2o, kitti):
        if not p.is_file():
            print(f"missing {p} (see {args.data / 'README.md'})", file=sys.stderr)
            return 1
    print(json.dumps(bench_g2o(g2o)), flush=True)
    print(json.dumps(bench_kitti(kitti, args.stride, args.seed, not args.no_extras)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
