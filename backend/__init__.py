"""backend: pose graph (a library). GTSAM iSAM2 with robust place factors, multi-session anchors,
map store, g2o I/O. Speaks numpy 4x4 float64 poses T_a_b; gtsam types stay inside.

Never imports ``slam``, ``frontend`` or ``loop_closure``.
"""

from backend.types import GpsMeasurement, OdometryEdge, PlaceConstraint, RobustKernel

__all__ = ["GpsMeasurement", "OdometryEdge", "PlaceConstraint", "RobustKernel"]
