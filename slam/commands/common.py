"""Options shared by several commands, and the rich console helpers (CLI only)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

DataRootOption = typer.Option(
    None, "--data-root", envvar="SLAM_DATA", help="Folder holding the datasets (default: $SLAM_DATA or ./data)."
)


def console(quiet: bool = False):
    """A rich console; when piped (scripts, CI logs) it is 160 columns wide so tables keep full names."""
    import sys

    from rich.console import Console

    return Console(quiet=quiet, stderr=False, width=None if sys.stdout.isatty() else 160)


def metrics_table(title: str, rows: list[tuple[str, object]]):
    from rich.table import Table

    t = Table(title=title, show_header=True, header_style="bold")
    t.add_column("metric")
    t.add_column("value", justify="right")
    for k, v in rows:
        if isinstance(v, float):
            v = f"{v:.4f}"
        t.add_row(k, str(v))
    return t


OptionalPath = Optional[Path]


def parse_params(items: list[str], flag: str = "--param") -> dict:
    """``key=value`` strings -> dict; values parsed as YAML scalars (numbers, true/false, null, lists)."""
    import yaml

    from slam.errors import ConfigError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{flag} {item!r}: expected KEY=VALUE")
        out[key.strip()] = yaml.safe_load(value)
    return out
