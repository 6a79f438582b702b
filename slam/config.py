"""Typed configuration: one dataclass section per component, YAML overrides, saved with results.

Usage::

    cfg = SlamConfig()                       # defaults
    cfg = load_config("my.yaml")             # defaults overridden by the YAML file
    cfg = apply_overrides(cfg, {"place_recognition": {"ds": 10}})
    save_config(cfg, out / "config.yaml")    # the effective config, next to the results
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from slam.errors import ConfigError
from slam.fileio import atomic_write_text


@dataclass
class OdometryConfig:
    source: str = "stereo"
    params: dict[str, Any] = field(default_factory=dict)  # passed to frontend.create_source


@dataclass
class DescriptorConfig:
    name: str = "patchnorm"  # patchnorm | openseqslam | onnx:PATH | torchvision:NAME
    params: dict[str, Any] = field(default_factory=dict)
    cache: bool = True


@dataclass
class PlaceRecognitionConfig:
    method: str = "deepseqslam"  # deepseqslam | seqslam | delta | diagonal | single
    ds: int = 10
    positions: str = "odometry"  # gt | gps:SIGMA | odometry | none; never gt by default
    params: dict[str, Any] = field(default_factory=dict)
    min_score: float = 0.0  # matches below this confidence are not used as constraints


@dataclass
class TrainingConfig:
    epochs: int | None = None  # None: the recognizer's own recipe (DeepSeqSLAM: imprinted, 0 epochs)
    lr: float = 1e-3
    batch_size: int = 64
    seed: int = 0
    device: str = "cpu"
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class BackendConfig:
    kernel: str = "cauchy"
    kernel_param: float = 3.0  # Cauchy c on whitened residuals: a true 6-DOF residual has norm ~2.4
    place_position_sigma_m: float | None = None  # None: from the data's scale (slam.pipeline.scale)
    gps_sigma_m: float = 3.0
    # a level prior on every pose (GTSAM AttitudeFactor: tilt only): the rig's up (the camera's -y,
    # through rig.T_body_left) is the world's up within this many degrees. A fact of a ground
    # vehicle with a level camera, for the dataset to state (None: no such prior); it gives the roll
    # that GPS positions along a straight road cannot see (a monocular chain drifts in it)
    level_sigma_deg: float | None = None
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class OutputConfig:
    root: str = "results"
    plots: bool = True
    report: bool = True


@dataclass
class SlamConfig:
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    descriptor: DescriptorConfig = field(default_factory=DescriptorConfig)
    place_recognition: PlaceRecognitionConfig = field(default_factory=PlaceRecognitionConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    backend: BackendConfig = field(default_factory=BackendConfig)
    output: OutputConfig = field(default_factory=OutputConfig)


def to_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def apply_overrides(cfg: Any, overrides: dict[str, Any], where: str = "config") -> Any:
    """Return a copy of the dataclass ``cfg`` with ``overrides`` merged in; unknown keys are errors."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(overrides).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        if key not in fields:
            raise ConfigError(f"{where}: unknown key {key!r}; known: {', '.join(fields)}")
        current = getattr(cfg, key)
        if dataclasses.is_dataclass(current):
            changes[key] = apply_overrides(current, value, f"{where}.{key}")
        elif isinstance(current, dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}.{key}: expected a mapping")
            changes[key] = {**current, **value}
        elif current is None and value is not None:
            changes[key] = _coerce_declared(value, fields[key].type, f"{where}.{key}")
        else:
            changes[key] = _coerce(value, current, f"{where}.{key}")
    return dataclasses.replace(cfg, **changes)


_DECLARED = {"int": 0, "float": 0.0, "bool": False, "str": ""}


def _coerce_declared(value: Any, annotation: Any, where: str) -> Any:
    """A field whose default is None: checked against its declared type (``float | None``: a
    number), as a field with a value is against that value's type; other annotations pass as is
    (a string like "abc" for ``level_sigma_deg`` was a TypeError deep in the backend)."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    first = text.replace("Optional[", "").split("|")[0].split("[")[0].strip()
    if first in _DECLARED:
        return _coerce(value, _DECLARED[first], where)
    return value


def _coerce(value: Any, current: Any, where: str) -> Any:
    if current is None or value is None:
        return value
    t = type(current)
    if t is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if t in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if t is int and float(value) != int(value):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return t(value)
    if t is str and not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    return value


def read_config_file(path: Path | str) -> dict[str, Any]:
    """The YAML mapping of sections in ``path``; a missing file, bad YAML or a non-mapping is a ConfigError."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections, got {type(data).__name__}")
    return data


def load_config(path: Path | str | None, base: SlamConfig | None = None) -> SlamConfig:
    cfg = base or SlamConfig()
    if path is None:
        return cfg
    return apply_overrides(cfg, read_config_file(path), where=str(path))


def save_config(cfg: Any, path: Path | str) -> Path:
    import yaml

    return atomic_write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))
