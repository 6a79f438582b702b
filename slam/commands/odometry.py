"""`slam odometry --sequence SEQ --source NAME`: run one odometry source, write trajectory + metrics."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from slam.commands.common import DataRootOption, console, metrics_table, parse_params
from slam.commands.progress import reporter


def parse_frames(spec: str | None, n: int) -> list[int] | None:
    """``START:STOP[:STEP]`` -> frame indices (None: all)."""
    from slam.errors import ConfigError

    if not spec:
        return None
    try:
        parts = [int(p) if p else None for p in spec.split(":")]
        return list(range(n))[slice(*parts)]
    except (ValueError, TypeError):
        raise ConfigError(f"--frames {spec!r}: expected START:STOP[:STEP]") from None


def register(app: typer.Typer) -> None:
    @app.command("odometry")
    def odometry(
        sequence: str = typer.Option(..., "--sequence", "-s", help="Sequence name or LOADER:PATH."),
        source: Optional[str] = typer.Option(None, "--source", help="stereo | mono | rgbd | kiss-icp | colmap | dataset | gps (default: config)."),
        output: Optional[Path] = typer.Option(None, "--output", "-o", help="Output folder (default: results/<sequence>/<time>/odometry)."),
        data_root: Optional[Path] = DataRootOption,
        param: List[str] = typer.Option([], "--param", "-p", help="Source parameter KEY=VALUE (repeatable)."),
        config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config (odometry section used)."),
        frames: Optional[str] = typer.Option(None, "--frames", help="Only frames START:STOP[:STEP]."),
        no_plots: bool = typer.Option(False, "--no-plots", help="Skip the PNG plots."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress (bars or log lines) or tables."),
    ) -> None:
        """Run an odometry source over a sequence; writes trajectory.tum/.kitti, metrics.json, plots."""
        import time

        from slam.config import SlamConfig, load_config
        from slam.datasets.registry import open_sequence
        from slam.odometry_run import run_odometry

        cfg = load_config(config) if config is not None else SlamConfig()
        name = source or cfg.odometry.source
        params = {**cfg.odometry.params, **parse_params(param)}
        ds = open_sequence(sequence, data_root)
        idx = parse_frames(frames, len(ds))
        safe = sequence.replace(":", "_").replace("/", "_").strip("_.")[-60:]
        out = output or Path(cfg.output.root) / safe / time.strftime("%Y%m%d-%H%M%S") / "odometry"
        c = console(quiet)
        stage = f"{name} odometry on {ds.name}"
        with reporter(quiet, transient=True) as prog:
            res = run_odometry(ds, name, params, out, idx, progress=lambda k, n: prog(stage, k, n),
                               plots=cfg.output.plots and not no_plots)
        rows: list[tuple[str, object]] = [("frames", res.frames), ("frames ok", res.frames_ok), ("fps", res.fps)]
        if res.metrics is not None:
            m = res.metrics
            rows += [("ATE RMSE (m)", m["ate_rmse_m"]), ("RPE trans RMSE (m)", m["rpe_trans_rmse_m"]),
                     ("RPE rot RMSE (deg)", m["rpe_rot_rmse_deg"]), ("align", m["align"]), ("scale", m["scale"])]
        c.print(metrics_table(f"{name} odometry on {ds.name}", rows))
        c.print(f"outputs in {out}")
