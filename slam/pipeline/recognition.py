"""Building the loop_closure pieces a session uses: descriptors (with the disk cache) and recognizers.

Only construction lives here (names -> the wing's classes); the maths is the wing's.
"""

from __future__ import annotations

import logging
from typing import Any

from slam.errors import ConfigError

log = logging.getLogger(__name__)

# The defaults below follow from the descriptor's kind, the same for `slam vpr`, `slam run` and the
# benchmarks (measured with benchmarks/generalization.py on every pair it has).
# Augmented reference copies for DeepSeqSLAM: cheap for patchnorm and measured +0.07 AUC at ds=2 on
# Nordland; ONNX on CPU is ~50 images/s, so none by default.
DEFAULT_AUGMENT = {"patchnorm": 8}
# Recognizer keywords. CNN embeddings are made to be compared by cosine as they are: whitened on one
# reference traversal (MobileNet), the diagonal match lost to the plain projection on 4 of 5 pairs
# (town seed 0 night the exception); pixel descriptors (patchnorm) gain from whitening wherever the
# condition changes.
DEFAULT_PARAMS = {"deepseqslam": {"onnx": {"whiten_power": 0.0}, "torchvision": {"whiten_power": 0.0}}}
# Keywords of every descriptor. DeepSeqSLAM's state: the imprinted network holds the ds frames of a
# window side by side, hidden // ds dims each, so the state's size caps what a window can tell
# apart. The paper's 512 units keep 51 dims a frame at ds 10 (of MobileNet's 1024, patchnorm's
# 2048); 2048 units keep 204. Measured (benchmarks/generalization.py, 66 rows): R@1 at or above
# single-frame and the diagonal on 61 rows with 2048 against 39 with 512, and on every untuned
# town row; the 512-unit model (the paper's) stays one keyword away (hidden: 512).
METHOD_PARAMS = {"deepseqslam": {"hidden": 2048}}


def default_params(method: str, descriptor: str) -> dict[str, Any]:
    """Recognizer keywords of the library's recipe: the method's (``METHOD_PARAMS``), then those
    that follow from the descriptor (e.g. no whitening of CNN embeddings)."""
    return {**METHOD_PARAMS.get(method, {}), **DEFAULT_PARAMS.get(method, {}).get(descriptor.partition(":")[0], {})}


def default_augment(descriptor: str) -> int:
    """Default number of augmented reference copies for a descriptor spec (e.g. 8 for patchnorm)."""
    return DEFAULT_AUGMENT.get(descriptor.partition(":")[0], 0)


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
