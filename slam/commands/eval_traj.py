"""`slam eval-traj EST GT`: ATE / RPE of a trajectory file against ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from slam.commands.common import console, metrics_table


def register(app: typer.Typer) -> None:
    @app.command("eval-traj")
    def eval_traj(
        est: Path = typer.Argument(..., help="Estimated trajectory file."),
        gt: Path = typer.Argument(..., help="Ground-truth trajectory file."),
        fmt: str = typer.Option("tum", "--format", "-f", help="tum | kitti | euroc (both files)."),
        gt_format: Optional[str] = typer.Option(None, "--gt-format", help="Format of GT if it differs."),
        align: str = typer.Option("se3", "--align", "-a", help="se3 | sim3 | none."),
        max_diff: float = typer.Option(0.01, "--max-diff", help="Max timestamp difference for association [s]."),
        est_times: Optional[Path] = typer.Option(None, "--est-times", help="KITTI times file for EST."),
        gt_times: Optional[Path] = typer.Option(None, "--gt-times", help="KITTI times file for GT."),
        json_out: Optional[Path] = typer.Option(None, "--json", help="Write the metrics as JSON here."),
        plot: Optional[Path] = typer.Option(None, "--plot", help="Write PNG plots into this folder."),
        quiet: bool = typer.Option(False, "--quiet", "-q"),
    ) -> None:
        """ATE (RMSE/mean/median/max) and RPE of EST against GT, evo's maths, one table."""
        from slam.evaluation.trajectory import Alignment, evaluate_trajectory
        from slam.errors import ConfigError
        from slam.fileio import atomic_write_json
        from slam.trajectory_io import TrajectoryFormat, read_trajectory

        try:
            f_est = TrajectoryFormat(fmt)
            f_gt = TrajectoryFormat(gt_format or fmt)
            al = Alignment(align)
        except ValueError as exc:
            raise ConfigError(f"{exc}; formats: tum, kitti, euroc; alignments: se3, sim3, none") from None
        if not max_diff >= 0:
            raise ConfigError(f"--max-diff: expected seconds >= 0, got {max_diff}")
        for opt, times, f in (("--est-times", est_times, f_est), ("--gt-times", gt_times, f_gt)):
            if times is not None and f is not TrajectoryFormat.kitti:
                raise ConfigError(f"{opt} is for KITTI files (which carry no clock); this one is {f.value}")
        e = read_trajectory(est, f_est, est_times)
        g = read_trajectory(gt, f_gt, gt_times)
        # KITTI files without times files carry no clock: pair poses by index, as evo_ape kitti does.
        by_index = f_est is TrajectoryFormat.kitti and f_gt is TrajectoryFormat.kitti and est_times is None and gt_times is None
        res = evaluate_trajectory(e, g, al, max_diff=max_diff, by_index=by_index)
        m = res.metrics
        c = console(quiet)
        c.print(
            metrics_table(
                f"{est.name} vs {gt.name} (align {m.align})",
                [
                    ("ATE RMSE (m)", m.ate_rmse_m),
                    ("ATE mean (m)", m.ate_mean_m),
                    ("ATE median (m)", m.ate_median_m),
                    ("ATE max (m)", m.ate_max_m),
                    ("RPE trans RMSE (m)", m.rpe_trans_rmse_m),
                    ("RPE rot RMSE (deg)", m.rpe_rot_rmse_deg),
                    ("pairs", m.pairs),
                    ("scale", m.scale),
                ],
            )
        )
        if json_out is not None:
            atomic_write_json(json_out, m.to_json())
        if plot is not None:
            from slam.evaluation.plots import plot_error_over_time, plot_trajectory_top_down

            plot.mkdir(parents=True, exist_ok=True)
            plot_trajectory_top_down(plot / "trajectory.png", res.est_aligned, res.gt_matched, f"{est.name} ({m.align})")
            plot_error_over_time(plot / "ate_over_time.png", res.gt_matched.timestamps, res.ate_errors, "ATE over time")
