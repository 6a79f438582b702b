"""frontend: odometry sources (a library). Speaks numpy: 4x4 float64 poses T_prev_curr, images, K.

Never imports ``slam``, ``loop_closure`` or ``backend``.
"""

from frontend.base import CameraModel, OdometrySource, OdometryStep, OfflineOdometrySource, StereoRig
from frontend.registry import available_sources, create_source, register_source

__all__ = [
    "CameraModel",
    "OdometrySource",
    "OdometryStep",
    "OfflineOdometrySource",
    "StereoRig",
    "available_sources",
    "create_source",
    "register_source",
]
