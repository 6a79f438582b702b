"""`slam datasets`: the registered loaders and sequence names, and whether their data is found."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from slam.commands.common import DataRootOption, console


def register(app: typer.Typer) -> None:
    @app.command("datasets")
    def datasets(data_root: Optional[Path] = DataRootOption) -> None:
        """List loaders (for LOADER:PATH) and registered sequences with their status."""
        from rich.table import Table

        from slam.datasets.registry import data_root as root_of, loaders, sequences

        root = root_of(data_root)
        c = console()
        t = Table(title="loaders (use as LOADER:PATH)")
        for col in ("loader", "description", "published at"):
            t.add_column(col)
        for name, info in sorted(loaders().items()):
            t.add_row(name, info.description, info.url or "-")
        c.print(t)
        s = Table(title=f"sequences (data root: {root})")
        for col in ("sequence", "loader", "condition", "default map", "path", "status"):
            s.add_column(col)
        for name, seq in sorted(sequences().items()):
            if seq.relpath is None:
                path, status = "-", "generated"
            else:
                p = root / seq.relpath
                path, status = str(p), ("found" if p.exists() else "missing")
            s.add_row(name, seq.loader, seq.condition, seq.reference or "-", path, status)
        c.print(s)
