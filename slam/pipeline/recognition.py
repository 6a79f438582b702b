"""Building the loop_closure pieces a session uses: descriptors (with the disk cache) and recognizers.

Only construction lives here (names -> the wing's classes); the maths is the wing's.
"""

from __future__ import annotations

import logging
from typing import Any

from slam.errors import ConfigError

log = logging.getLogger(__name__)

def recognizer_class(method: str):
    """The class of ``method`` from loop_closure's registry (imported on first use)."""
    from loop_closure.registry import recognizer_info

    try:
        return recognizer_info(method).load()
    except KeyError as exc:
        raise ConfigError(str(exc).strip("'\"")) from None


def make_recognizer(method: str, ds: int, params: dict[str, Any] | None = None):
    """A fresh (unfitted) recognizer of ``method`` with sequence length ``ds``."""
    from loop_closure.registry import create_recognizer, recognizer_info

    try:
        recognizer_info(method)
    except KeyError as exc:
        raise ConfigError(str(exc).strip("'\"")) from None
    try:
        return create_recognizer(method, ds, **(params or {}))
    except TypeError as exc:
        raise ConfigError(f"place_recognition.params for {method}: {exc}") from None


def make_descriptor(spec: str, params: dict[str, Any] | None = None):
    from loop_closure.descriptors import create_descriptor

    try:
        return create_descriptor(spec, **(params or {}))
    except (KeyError, ValueError) as exc:
        raise ConfigError(f"descriptor {spec!r}: {exc}") from None
