"""`slam map` and `slam run`: the mapping and localization sessions (thin wrappers over
``slam.pipeline``)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from slam.commands.common import DataRootOption, console, metrics_table
from slam.commands.progress import reporter
from frontend.registry import available_sources
from loop_closure.registry import recognizers

DEFAULT_QUERY = "synthetic-night"

_KEY_ROWS = (
    ("fused ATE RMSE, map frame [m]", "ate_rmse_m"),
    ("odometry-only ATE RMSE (se3) [m]", "ate_rmse_odometry_only_m"),
    ("reloc radius (place tolerance, data's scale)", "reloc_radius"),
    ("reloc recall", "reloc_recall"),
    ("reloc precision", "reloc_precision"),
    ("time to first reloc [frames]", "time_to_first_reloc_frames"),
    ("place matches PR-AUC", "pr_auc"),
    ("odometry failed-step share", "odometry_failed_share"),
    ("frames", "frames"),
    ("seconds", "seconds"),
    ("fps", "fps"),
)


def _options(sequence: str, config: Optional[Path], odometry: Optional[str], place_recognition: Optional[str],
             descriptor: Optional[str], ds: Optional[int], map_odometry: Optional[str] = None):
    from slam.pipeline.presets import preset_for
    from slam.pipeline.settings import load_session_config

    overrides: dict = {}
    if odometry:
        overrides.setdefault("odometry", {})["source"] = odometry
    if place_recognition:
        overrides.setdefault("place_recognition", {})["method"] = place_recognition
    if descriptor:
        overrides.setdefault("descriptor", {})["name"] = descriptor
    if ds is not None:
        overrides.setdefault("place_recognition", {})["ds"] = ds
    if map_odometry:
        overrides.setdefault("session", {}).setdefault("mapping", {})["odometry"] = map_odometry
    name, preset = preset_for(sequence)
    return load_session_config(config, overrides, preset, name)


def register(app: typer.Typer) -> None:
    @app.command("map")
    def map_cmd(
        sequence: str = typer.Option(..., "--sequence", "-s", help="Reference traversal (name or LOADER:PATH)."),
        odometry: Optional[str] = typer.Option(None, "--odometry", help=f"Odometry source ({', '.join(available_sources())})."),
        place_recognition: Optional[str] = typer.Option(None, "--place-recognition", help=" | ".join(recognizers()) + "."),
        descriptor: Optional[str] = typer.Option(None, "--descriptor", help="Global image descriptor (see `slam vpr --help`)."),
        ds: Optional[int] = typer.Option(None, "--ds", help="Sequence length of the place recognizer."),
        config: Optional[Path] = typer.Option(None, "--config", help="YAML file, one section per component."),
        output: Optional[Path] = typer.Option(None, "--output", "-o", help="Map folder (default <results>/maps/<sequence>/<odometry>__<descriptor>__<recognizer>__<loader options>)."),
        data_root: Optional[Path] = DataRootOption,
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress (bars or log lines) or tables."),
    ) -> None:
        """Mapping session: odometry (+GPS) -> pose graph with loop closures -> map; trains the recognizer."""
        from slam.pipeline import build_map, default_map_dir

        cfg = _options(sequence, config, odometry, place_recognition, descriptor, ds)
        map_dir = output or default_map_dir(cfg, sequence)
        with reporter(quiet) as prog:
            res = build_map(sequence, cfg, map_dir, data_root=data_root, progress=prog)
        c = console(quiet)
        c.print(metrics_table(f"map of {sequence} -> {res.map_dir}", list(res.summary.items())))

    @app.command("run")
    def run_cmd(
        sequence: str = typer.Option(DEFAULT_QUERY, "--sequence", "-s", help="Query traversal (name or LOADER:PATH)."),
        map_ref: Optional[str] = typer.Option(None, "--map", "-m", help="Reference traversal of the map (default: the sequence's registered reference)."),
        odometry: Optional[str] = typer.Option(None, "--odometry", help=f"Odometry source ({', '.join(available_sources())})."),
        map_odometry: Optional[str] = typer.Option(None, "--map-odometry", help="Odometry source the map is built with (default: --odometry's); e.g. a stereo survey map for a GPS or mono query."),
        place_recognition: Optional[str] = typer.Option(None, "--place-recognition", help=" | ".join(recognizers()) + "."),
        descriptor: Optional[str] = typer.Option(None, "--descriptor", help="Global image descriptor."),
        ds: Optional[int] = typer.Option(None, "--ds", help="Sequence length of the place recognizer."),
        config: Optional[Path] = typer.Option(None, "--config", help="YAML file, one section per component."),
        output: Optional[Path] = typer.Option(None, "--output", "-o", help="Results folder (default results/<sequence>/<timestamp>)."),
        data_root: Optional[Path] = DataRootOption,
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress (bars or log lines) or tables."),
        rerun: Optional[Path] = typer.Option(None, "--rerun", help="Record the session for the rerun viewer to this .rrd file (extra: viewer)."),
        viewer: bool = typer.Option(False, "--viewer", help="Open the rerun viewer on the session (needs a display; extra: viewer)."),
        ground_truth: Optional[Path] = typer.Option(None, "--ground-truth", help="Place truth for the place metrics: VPR-Bench .npy (query, references rows), .npz (GThard/GTsoft) or .csv (query,reference rows); query frames x map places. Default: the traversals' poses."),
    ) -> None:
        """Localization session of SEQUENCE in the map of --map (built first if missing)."""
        from slam.pipeline import run_session
        from slam.pipeline.viewer import ViewerOptions, check_viewer

        cfg = _options(sequence, config, odometry, place_recognition, descriptor, ds, map_odometry)
        if ground_truth is not None:
            cfg.session.evaluation.ground_truth = str(ground_truth)
        view = check_viewer(ViewerOptions(rerun, viewer))  # before the run: a missing extra costs no session
        with reporter(quiet) as prog:
            res = run_session(sequence, map_ref, cfg, output=output, data_root=data_root, progress=prog, viewer=view)
        c = console(quiet)
        rows = [(label, res.metrics.get(key)) for label, key in _KEY_ROWS]
        c.print(metrics_table(f"{sequence} in the map of {res.reference}", rows))
        c.print(f"results: {res.run_dir}  (report: {res.run_dir / 'report.html'})")
        if "rerun" in res.files:
            c.print(f"rerun recording: {res.files['rerun']}  (watch it: rerun {res.files['rerun']})")
