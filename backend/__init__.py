"""backend: pose graph (a library). GTSAM iSAM2 with robust place factors, multi-session anchors,
map store, g2o I/O. Speaks numpy 4x4 float64 poses T_a_b; gtsam types stay inside.

Never imports ``slam``, ``frontend`` or ``loop_closure``; gtsam / open3d are imported lazily.

Keys: NodeKey(session, index) -> gtsam.Symbol(letter, index), letter 'x' for session 0 (the map),
'y', 'z', 'b', ... for localization sessions (backend.keys.SESSION_LETTERS); Symbol('a', s) is the
anchor T_map_session of session s.
"""

from backend.errors import BackendError, G2oFormatError, MapFormatError
from backend.graph import PoseGraph, SessionTrajectory
from backend.map_store import KeyframeFeatures, MapData, MapStore, PlaceModelRef, load_map, save_map
from backend.point_cloud import PointCloudData
from backend.types import (
    BatchStats,
    GpsMeasurement,
    NodeKey,
    OdometryEdge,
    PlaceConstraint,
    PoseGraphParams,
    RobustKernel,
    UpdateStats,
)

__all__ = [
    "BackendError",
    "BatchStats",
    "G2oFormatError",
    "GpsMeasurement",
    "KeyframeFeatures",
    "MapData",
    "MapStore",
    "MapFormatError",
    "NodeKey",
    "OdometryEdge",
    "PlaceConstraint",
    "PlaceModelRef",
    "PointCloudData",
    "PoseGraph",
    "PoseGraphParams",
    "RobustKernel",
    "SessionTrajectory",
    "UpdateStats",
    "load_map",
    "save_map",
]
