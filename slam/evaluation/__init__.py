"""Metrics: trajectory (ATE/RPE via evo), place recognition (PR curve, AUC, recall@N), relocalization."""

from slam.evaluation.trajectory import Alignment, TrajectoryMetrics, evaluate_trajectory

__all__ = ["Alignment", "TrajectoryMetrics", "evaluate_trajectory"]
