"""The one registry of place recognizers: name -> class and what the recognizer needs and offers.

The application (sessions, `slam vpr`, the benchmarks and the help texts) reads it; modules are
imported only when their recognizer is created, so ``import loop_closure`` stays light.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class RecognizerInfo:
    name: str
    target: str  # "module:Class", imported on first use
    summary: str
    sequence: bool  # matches windows of the last ds frames (False: one frame, ds is ignored)
    positions: bool  # takes a position input beside the descriptors (fit / match_topk positions)
    trained: bool  # fit trains a model worth saving (save / load); others refit from descriptors
    augmented: bool  # fit takes photometrically augmented copies of the reference (augmented=)
    self_search: bool  # can search a traversal against itself (loop closure: it names frames, not trained places)

    def load(self):
        module, attr = self.target.split(":")
        return getattr(importlib.import_module(module), attr)


_REGISTRY: dict[str, RecognizerInfo] = {}


def register_recognizer(info: RecognizerInfo) -> None:
    _REGISTRY[info.name] = info


def recognizers() -> dict[str, RecognizerInfo]:
    """name -> info, in registration order."""
    return dict(_REGISTRY)


def recognizer_info(name: str) -> RecognizerInfo:
    if name not in _REGISTRY:
        raise KeyError(f"unknown place recognition method {name!r}; choose from {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def create_recognizer(name: str, ds: int, **params: Any):
    """A fresh (unfitted) recognizer; ``ds`` is passed to sequence methods only."""
    info = recognizer_info(name)
    cls = info.load()
    return cls(ds=ds, **params) if info.sequence else cls(**params)


for _info in (
    RecognizerInfo("deepseqslam", "loop_closure.deepseqslam:DeepSeqSLAM",
                   "CNN descriptor + position -> LSTM over ds frames -> one output per reference place",
                   sequence=True, positions=True, trained=True, augmented=True, self_search=False),
    RecognizerInfo("seqslam", "loop_closure.seqslam:SeqSLAM", "SeqSLAM: contrast-enhanced difference matrix, best velocity line",
                   sequence=True, positions=False, trained=False, augmented=False, self_search=True),
    RecognizerInfo("delta", "loop_closure.delta:DeltaDescriptors", "Delta Descriptors: smoothed descriptor change over ds frames",
                   sequence=True, positions=False, trained=False, augmented=False, self_search=True),
    RecognizerInfo("diagonal", "loop_closure.diagonal:DiagonalMatch", "mean cosine similarity along the velocity-1 diagonal",
                   sequence=True, positions=False, trained=False, augmented=False, self_search=True),
    RecognizerInfo("single", "loop_closure.single:SingleFrame", "single-frame cosine retrieval",
                   sequence=False, positions=False, trained=False, augmented=False, self_search=True),
):
    register_recognizer(_info)


def recipe(recognizer) -> dict[str, Any]:
    """What a fitted recognizer ran with, JSON-safe: its class and its settings (DeepSeqSLAM: the
    whole DeepSeqSLAMSettings, e.g. hidden units, effective whitening, epochs / imprinting)."""
    from dataclasses import asdict, is_dataclass

    out: dict[str, Any] = {"class": type(recognizer).__name__, "ds": int(getattr(recognizer, "ds", 1))}
    settings = getattr(recognizer, "settings", None)
    if is_dataclass(settings):
        out["settings"] = {k: v for k, v in asdict(settings).items() if isinstance(v, (int, float, str, bool, type(None), dict, list))}
    for name in ("pca", "block_rows"):
        if hasattr(recognizer, name):
            out[name] = getattr(recognizer, name)
    return out
