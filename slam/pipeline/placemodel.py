"""The map's place model: fitting the configured recognizer on the reference, saving, loading.

DeepSeqSLAM trains (with a checkpoint every epoch in ``model/checkpoints/``, resumed after an
interruption) and is saved to ``model/deepseqslam.pt``; the other methods have no weights and are
re-fitted from the map's descriptors when loaded (milliseconds).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from slam.errors import ConfigError, MapError
from slam.fileio import atomic_write_json
from slam.pipeline.recognition import default_params, make_recognizer
from slam.pipeline.settings import EffectiveConfig
from slam.pipeline.stages import ProgressFn
from loop_closure.registry import recognizer_info

log = logging.getLogger(__name__)

MODEL_FILE = "deepseqslam.pt"
INFO_FILE = "place_model.json"


def position_frame(mode: str) -> str | None:
    """How a recognizer uses the positions of ``place_recognition.positions``."""
    from slam.errors import ConfigError
    from slam.positions import parse_mode, uses_route

    name, _ = parse_mode(mode)
    if uses_route(mode):
        raise ConfigError(f"place_recognition.positions = {mode!r}: odometry:map is an evaluation mode of slam vpr "
                          "and the benchmarks; slam run tracks in the map frame with its own backend: use odometry")
    return {"gt": "absolute", "gps": "absolute", "odometry": "relative", "none": None}[name]


def deepseqslam_kwargs(cfg: EffectiveConfig) -> dict[str, Any]:
    pr, tr = cfg.slam.place_recognition, cfg.slam.training
    kw: dict[str, Any] = {"epochs": tr.epochs, "lr": tr.lr, "batch_size": tr.batch_size, "seed": tr.seed,
                          "device": tr.device, "position_frame": position_frame(pr.positions)}
    kw.update(default_params(pr.method, cfg.slam.descriptor.name))  # the descriptor's defaults, as slam vpr
    kw.update(tr.params)
    kw.update(pr.params)
    return kw


def checkpoint_dir(model_dir: Path, ds: int, kwargs: dict[str, Any], descriptors: np.ndarray) -> Path:
    """Checkpoints live under a key of what defines the network and its training (ds, settings,
    reference size): an interrupted identical run resumes, a changed config trains afresh instead
    of failing on a checkpoint of another network."""
    import hashlib

    key = json.dumps({"ds": ds, "kwargs": kwargs, "shape": list(descriptors.shape)}, sort_keys=True, default=str)
    return model_dir / "checkpoints" / hashlib.sha1(key.encode()).hexdigest()[:12]


def fit_place_model(cfg: EffectiveConfig, descriptors: np.ndarray, positions: np.ndarray | None, model_dir: Path,
                    progress: ProgressFn | None = None, stage: str = "training",
                    augmented: np.ndarray | None = None) -> dict[str, Any]:
    """Fit the recognizer of ``place_recognition.method`` on the reference (N, D) descriptors and
    (N, 2) positions (metres, map frame), with optional (A, N, D) descriptors of augmented copies
    of the reference images (DeepSeqSLAM only); returns what ``place_model.json`` records."""
    pr = cfg.slam.place_recognition
    model_dir.mkdir(parents=True, exist_ok=True)
    info: dict[str, Any] = {"method": pr.method, "ds": pr.ds, "positions": pr.positions, "params": pr.params}
    if progress is not None:
        progress(stage, 0, 1)
    if recognizer_info(pr.method).trained:  # DeepSeqSLAM, the one trained recognizer
        from loop_closure.deepseqslam import DeepSeqSLAM

        kwargs = deepseqslam_kwargs(cfg)
        try:
            rec = DeepSeqSLAM(ds=pr.ds, checkpoint_dir=checkpoint_dir(model_dir, pr.ds, kwargs, descriptors),
                              resume=True, **kwargs)
        except TypeError as exc:
            raise ConfigError(f"deepseqslam parameters (training.params / place_recognition.params): {exc}") from None
        pos = positions if rec.settings.position_frame is not None else None
        result = rec.fit(descriptors, pos, augmented=augmented)
        info["augmented_copies"] = 0 if augmented is None else int(len(augmented))
        rec.save(model_dir / MODEL_FILE)
        info["file"] = MODEL_FILE
        info["train"] = {k: v for k, v in getattr(result, "__dict__", {}).items() if isinstance(v, (int, float, str))}
    else:
        make_recognizer(pr.method, pr.ds, pr.params).fit(descriptors, None)  # validates the parameters
    atomic_write_json(model_dir / INFO_FILE, info)
    if progress is not None:
        progress(stage, 1, 1)
    return info


def load_place_model(model_dir: Path, descriptors: np.ndarray, positions: np.ndarray | None):
    """The fitted recognizer of a map (DeepSeqSLAM from its file; others re-fitted)."""
    p = Path(model_dir) / INFO_FILE
    if not p.exists():
        raise MapError(f"{model_dir}: no {INFO_FILE}; the map's training stage did not finish (rerun `slam map`)")
    try:
        info = json.loads(p.read_text())
        info["method"], info["ds"]
    except (ValueError, KeyError, TypeError) as exc:
        raise MapError(f"{p}: unreadable place-model record ({exc}); rerun `slam map` to rebuild it") from None
    if recognizer_info(info["method"]).trained:
        from loop_closure.deepseqslam import DeepSeqSLAM

        f = Path(model_dir) / info.get("file", MODEL_FILE)
        if not f.exists():
            raise MapError(f"{f}: the trained DeepSeqSLAM model is missing (rerun `slam map`)")
        try:
            return DeepSeqSLAM.load(f), info
        except Exception as exc:  # noqa: BLE001 - torch raises RuntimeError / pickle / EOF errors on bad files
            raise MapError(f"{f}: unreadable DeepSeqSLAM model ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                           f"rebuild it: delete {Path(model_dir).parent / 'stages' / 'training.json'} and rerun") from None
    rec = make_recognizer(info["method"], int(info["ds"]), info.get("params") or {})
    rec.fit(descriptors, None)
    return rec, info
