"""`slam render --sequence synthetic-night --sheet out.png`: a contact sheet of a sequence (for the
synthetic town: the same places under day, night, snow and rain)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from slam.commands.common import DataRootOption, console


def register(app: typer.Typer) -> None:
    @app.command("render")
    def render(
        sequence: str = typer.Option("synthetic-night", "--sequence", "-s", help="Sequence name or LOADER:PATH."),
        sheet: Path = typer.Option(..., "--sheet", help="Write the contact sheet PNG here."),
        frames: int = typer.Option(4, "--frames", "-n", min=1, max=16, help="Frames per row (per condition)."),
        data_root: Optional[Path] = DataRootOption,
        quiet: bool = typer.Option(False, "--quiet", "-q"),
    ) -> None:
        """Render a few frames of a sequence into one PNG; synthetic sequences get one row per condition."""
        import cv2

        from slam.datasets.registry import open_sequence, resolve_spec
        from slam.datasets.synthetic.sheet import contact_sheet
        from slam.errors import SlamError
        from slam.fileio import atomic_write_bytes

        ds = open_sequence(sequence, data_root)
        others = []
        if resolve_spec(sequence, data_root).loader.name == "synthetic":
            from slam.datasets.synthetic import CONDITIONS, SyntheticDataset

            others = [SyntheticDataset(c, seed=ds.seed, width=ds.width, height=ds.height, lidar=False)
                      for c in CONDITIONS if c != ds.condition]
        img = contact_sheet(ds, frames, others)
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise SlamError(f"could not encode the contact sheet for {sheet}")
        atomic_write_bytes(sheet, buf.tobytes())
        console(quiet).print(f"wrote {sheet} ({img.shape[1]}x{img.shape[0]}, {1 + len(others)} rows x {frames} frames)")
