"""`slam vpr --reference SEQ --query SEQ --method M --ds N`: place recognition + PR metrics."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from slam.commands.common import DataRootOption, console, metrics_table, parse_params
from slam.commands.progress import reporter
from loop_closure.registry import recognizers


def register(app: typer.Typer) -> None:
    @app.command("vpr")
    def vpr(
        reference: str = typer.Option(..., "--reference", "-r", help="Reference sequence (name, LOADER:PATH, folder:DIR)."),
        query: str = typer.Option(..., "--query", "-q", help="Query sequence."),
        method: str = typer.Option("seqslam", "--method", "-m", help=" | ".join(recognizers()) + "."),
        ds: int = typer.Option(10, "--ds", help="Sequence length (frames)."),
        descriptor: str = typer.Option("patchnorm", "--descriptor", "-d", help="patchnorm | openseqslam | onnx:PATH | torchvision:NAME."),
        descriptor_param: List[str] = typer.Option([], "--descriptor-param", help="Descriptor parameter KEY=VALUE (repeatable)."),
        positions: str = typer.Option("none", "--positions", help="gt | gps:SIGMA | odometry | odometry:map | none (gt/gps/odometry feed deepseqslam; odometry:map also runs any method through the route filter along the reference route)."),
        param: List[str] = typer.Option([], "--param", "-p", help="Recognizer parameter KEY=VALUE (repeatable)."),
        output: Optional[Path] = typer.Option(None, "--output", "-o", help="Output folder (default: results/<query>/vpr-...)."),
        data_root: Optional[Path] = DataRootOption,
        ground_truth: Optional[Path] = typer.Option(None, "--ground-truth", help="Truth file: VPR-Bench .npy (query, references rows), .npz (GThard/GTsoft matrices) or .csv (query,reference rows). Default: frame alignment or positions, else none (matches only)."),
        top_k: int = typer.Option(5, "--top-k", help="Matches per query written to matches.csv."),
        tolerance: Optional[int] = typer.Option(None, "--tolerance", help="Correct within this many frames (default ds + 10)."),
        max_distance: Optional[float] = typer.Option(None, "--max-distance", help="Instead: correct within this many metres."),
        frames: Optional[int] = typer.Option(None, "--frames", help="Use only the first N frames of each traversal."),
        cache_dir: Optional[Path] = typer.Option(None, "--cache-dir", envvar="SLAM_CACHE", help="Descriptor cache root."),
        no_cache: bool = typer.Option(False, "--no-cache", help="Do not read or write cached descriptors."),
        no_plots: bool = typer.Option(False, "--no-plots", help="Skip the PNG plots."),
        seed: int = typer.Option(0, "--seed", help="Seed of the simulated GPS / odometry noise."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress (bars or log lines) or tables."),
    ) -> None:
        """Match QUERY against REFERENCE; writes metrics.json, matches.csv, score_matrix.png (and pr_curve.png with ground truth)."""
        from slam.vpr_run import VprOptions, run_vpr

        opts = VprOptions(
            reference=reference, query=query, method=method, ds=ds, descriptor=descriptor,
            descriptor_params=parse_params(descriptor_param, "--descriptor-param"), positions=positions,
            params=parse_params(param, "--param"), output=None if output is None else str(output),
            data_root=None if data_root is None else str(data_root),
            cache_dir="" if no_cache else (None if cache_dir is None else str(cache_dir)),
            tolerance=tolerance, max_distance_m=max_distance, frames=frames, plots=not no_plots, seed=seed,
            top_k=top_k, ground_truth=None if ground_truth is None else str(ground_truth),
        )
        c = console(quiet)
        with reporter(quiet, transient=True) as progress:
            res = run_vpr(opts, progress)
        m = res.metrics
        keys = ("auc", "average_precision", "recall_at_1", "recall_at_5", "recall_at_10", "precision_at_100_recall",
                "tolerance_frames", "frames", "match_seconds", "train_seconds")
        if "auc" not in m:  # no ground truth: no accuracy to show
            keys = ("frames", "reference_frames", "top_k", "match_seconds", "train_seconds")
        rows = [(k, m[k]) for k in keys] + [("ground_truth", m["ground_truth"])]
        c.print(metrics_table(f"{m['method']} ds={m['ds']} {m['descriptor']} positions={m['positions']}", rows))
        c.print(f"results: {res.output}")
