"""Datasets: one module per dataset, each registering its loader and sequence names."""

from slam.datasets.base import Dataset, Frame, GpsFix
from slam.datasets.registry import (
    LoaderInfo,
    SequenceInfo,
    default_reference,
    loaders,
    open_sequence,
    register_loader,
    register_sequence,
    resolve_spec,
    sequences,
)

__all__ = [
    "Dataset",
    "Frame",
    "GpsFix",
    "LoaderInfo",
    "SequenceInfo",
    "default_reference",
    "loaders",
    "open_sequence",
    "register_loader",
    "register_sequence",
    "resolve_spec",
    "sequences",
]
