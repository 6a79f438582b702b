"""A registry of odometry sources by name; source modules import lazily when created."""

from __future__ import annotations

import importlib
from typing import Any, Callable

from frontend.base import OdometrySource, StereoRig

# name -> "module:factory". Modules are imported only when their source is created, so that
# `import frontend` stays light (cv2, kiss_icp, pycolmap load on demand).
_SOURCES: dict[str, str] = {}
_FACTORIES: dict[str, Callable[..., OdometrySource]] = {}


def register_source(name: str, target: str | Callable[..., OdometrySource]) -> None:
    if isinstance(target, str):
        _SOURCES[name] = target
    else:
        _FACTORIES[name] = target


def available_sources() -> list[str]:
    return sorted(set(_SOURCES) | set(_FACTORIES))


def create_source(name: str, rig: StereoRig | None = None, **params: Any) -> OdometrySource:
    """Build the source ``name`` for ``rig`` with keyword parameters from its config section."""
    if name not in _FACTORIES:
        if name not in _SOURCES:
            raise KeyError(f"unknown odometry source {name!r}; available: {', '.join(available_sources())}")
        module, attr = _SOURCES[name].split(":")
        _FACTORIES[name] = getattr(importlib.import_module(module), attr)
    return _FACTORIES[name](rig=rig, **params)


# The built-in sources (each in its own module).
for _name, _target in {
    "stereo": "frontend.stereo:StereoOdometry",
    "mono": "frontend.mono:MonoOdometry",
    "rgbd": "frontend.rgbd:RgbdOdometry",
    "kiss-icp": "frontend.lidar:KissIcpOdometry",
    "colmap": "frontend.colmap:ColmapOdometry",
    "dataset": "frontend.dataset_odometry:DatasetOdometry",
    "gps": "frontend.gps:GpsOdometry",
}.items():
    register_source(_name, _target)
