"""Loaders by name, and sequence names -> (loader, path under the data root).

A sequence is named either by a registered name (``robotcar-night``, ``synthetic-day``), resolved
under ``--data-root`` or ``$SLAM_DATA``, or as ``LOADER:PATH`` (``kitti:/data/kitti/sequences/00``).
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from slam.datasets.base import Dataset
from slam.errors import DatasetNotFoundError, UnknownSequenceError

# Each dataset module registers its loader and sequences when imported.
DATASET_MODULES = (
    "slam.datasets.synthetic",
    "slam.datasets.kitti",
    "slam.datasets.tum",
    "slam.datasets.euroc",
    "slam.datasets.sevenscenes",
    "slam.datasets.robotcar",
    "slam.datasets.nordland",
    "slam.datasets.folder",
)


@dataclass(frozen=True)
class LoaderInfo:
    """open(path, **options) -> Dataset. ``path`` is None for generated (synthetic) data."""

    name: str
    open: Callable[..., Dataset]
    description: str
    layout: str = ""
    url: str = ""
    needs_path: bool = True


@dataclass(frozen=True)
class SequenceInfo:
    """A registered name: ``loader`` opens ``relpath`` under the data root with ``options``."""

    name: str
    loader: str
    relpath: str | None
    condition: str = ""
    reference: str | None = None  # the map this sequence localizes against by default
    options: dict[str, Any] = field(default_factory=dict)


_LOADERS: dict[str, LoaderInfo] = {}
_SEQUENCES: dict[str, SequenceInfo] = {}
_loaded = False


def register_loader(info: LoaderInfo) -> None:
    _LOADERS[info.name] = info


def register_sequence(info: SequenceInfo) -> None:
    _SEQUENCES[info.name] = info


def _load_modules() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for mod in DATASET_MODULES:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:  # a real missing dependency inside a loader: report it
                raise


def loaders() -> dict[str, LoaderInfo]:
    _load_modules()
    return dict(_LOADERS)


def sequences() -> dict[str, SequenceInfo]:
    _load_modules()
    return dict(_SEQUENCES)


def data_root(explicit: Path | str | None = None) -> Path:
    """``explicit``, else ``$SLAM_DATA``, else ``./data``."""
    if explicit is not None:
        return Path(explicit).expanduser()
    env = os.environ.get("SLAM_DATA")
    return Path(env).expanduser() if env else Path("data")


@dataclass(frozen=True)
class ResolvedSequence:
    spec: str
    loader: LoaderInfo
    path: Path | None
    options: dict[str, Any]
    sequence: SequenceInfo | None


def resolve_spec(spec: str, root: Path | str | None = None) -> ResolvedSequence:
    """Turn a sequence name or LOADER:PATH into a loader and path, without opening it."""
    _load_modules()
    if spec in _SEQUENCES:
        seq = _SEQUENCES[spec]
        loader = _LOADERS[seq.loader]
        path = None if seq.relpath is None else data_root(root) / seq.relpath
        return ResolvedSequence(spec, loader, path, dict(seq.options), seq)
    if ":" in spec:
        name, _, rest = spec.partition(":")
        if name in _LOADERS:
            loader = _LOADERS[name]
            if loader.needs_path:
                if not rest:
                    raise UnknownSequenceError(f"{spec!r}: give a path after '{name}:'")
                return ResolvedSequence(spec, loader, Path(rest).expanduser(), {}, None)
            return ResolvedSequence(spec, loader, None, {"variant": rest} if rest else {}, None)
    known = ", ".join(sorted(_SEQUENCES)) or "none"
    raise UnknownSequenceError(
        f"unknown sequence {spec!r}: use a registered name ({known}) or LOADER:PATH with a loader "
        f"among {', '.join(sorted(_LOADERS)) or 'none'}; `slam datasets` lists them"
    )


def open_sequence(spec: str, root: Path | str | None = None, **options: Any) -> Dataset:
    """Open a dataset by sequence name or LOADER:PATH. A missing folder is a DatasetNotFoundError."""
    r = resolve_spec(spec, root)
    if r.loader.needs_path:
        assert r.path is not None
        if not r.path.exists():
            raise DatasetNotFoundError(r.path, r.loader.layout, r.loader.url)
        return r.loader.open(r.path, **{**r.options, **options})
    return r.loader.open(None, **{**r.options, **options})


def default_reference(spec: str) -> str | None:
    """The map a query sequence pairs with by default (robotcar-night -> robotcar-day)."""
    _load_modules()
    if spec in _SEQUENCES:
        return _SEQUENCES[spec].reference
    return None
