"""Building the loop_closure pieces a session uses: descriptors (with the disk cache) and recognizers.

Only construction lives here (names -> the wing's classes); the maths is the wing's.
"""

from __future__ import annotations

import importlib
import logging
from typing import Any

from slam.errors import ConfigError

log = logging.getLogger(__name__)

# method name -> "module:class" of loop_closure (imported when used).
RECOGNIZERS = {
    "single": "loop_closure.single:SingleFrame",
    "seqslam": "loop_closure.seqslam:SeqSLAM",
    "delta": "loop_closure.delta:DeltaDescriptors",
    "diagonal": "loop_closure.diagonal:DiagonalMatch",
    "deepseqslam": "loop_closure.deepseqslam:DeepSeqSLAM",
}


def recognizer_class(method: str):
    if method not in RECOGNIZERS:
        raise ConfigError(f"unknown place recognition method {method!r}; choose from {', '.join(RECOGNIZERS)}")
    module, attr = RECOGNIZERS[method].split(":")
    return getattr(importlib.import_module(module), attr)


def make_recognizer(method: str, ds: int, params: dict[str, Any] | None = None):
    """A fresh (unfitted) recognizer of ``method`` with sequence length ``ds``."""
    cls = recognizer_class(method)
    try:
        return cls(ds=ds, **(params or {}))
    except TypeError as exc:
        raise ConfigError(f"place_recognition.params for {method}: {exc}") from None


def make_descriptor(spec: str, params: dict[str, Any] | None = None):
    from loop_closure.descriptors import create_descriptor

    try:
        return create_descriptor(spec, **(params or {}))
    except (KeyError, ValueError) as exc:
        raise ConfigError(f"descriptor {spec!r}: {exc}") from None
