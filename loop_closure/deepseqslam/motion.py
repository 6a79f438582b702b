"""DeepSeqSLAM's motion term for relative (odometry) positions: how well a query window's path
fits each reference window's path (torch imported when it is computed)."""

from __future__ import annotations

# Window-shape likelihood for relative (odometry) positions: the logits get
# -|s_q - s_r|^2 / (2 sigma^2 ds), s = the window's path relative to its first frame, chord along
# +x (``windows.relative_to_window``), sigma in metres RMS per window point. Nordland
# summer->winter, full route, simulated wheel odometry x 1 / 2 / 4 / 8 its default noise
# (``slam.positions.OdometryNoise``), AUC (vision alone: ds 2 0.201, ds 10 0.473):
#   ds 10: sigma 5 m 0.909 / 0.836 / 0.469 / 0.117; 10 m 0.872 / 0.847 / 0.639 / 0.273;
#          20 m 0.796 / 0.787 / 0.721 / 0.471
#   ds 2:  sigma 5 m 0.334 / 0.304 / 0.234 / 0.150; 10 m 0.298 / 0.291 / 0.263 / 0.206
# 10 m never fell below vision alone up to x4 noise: the default; set it to your odometry's error
# over a window. "auto" calibrates sigma per query window from its best-fitting reference shape,
# 2 sigma_q^2 = min_r |s_q - s_r|^2 / (MOTION_AUTO_K ds) (at least 1 m^2): at ds 10 0.916 / 0.844
# / 0.731 / 0.548, but at ds 2 (one step length: many windows fit it exactly) 0.196, below vision.
DEFAULT_MOTION_SIGMA_M = 10.0
MOTION_AUTO_K = 2.0
MOTION_FLOOR_M2 = 1.0


def motion_logits(q_shapes, ref_shapes, ref_sq, ds: int, sigma: float | str):
    """The motion term (B, N) torch float32 of query window shapes (B, 2 ds) against reference
    window shapes (N, 2 ds) (``windows.window_shapes``; ref_sq = their squared norms (N,)):
    -|s_q - s_r|^2 / (2 sigma^2 ds), sigma in metres or "auto" (see DEFAULT_MOTION_SIGMA_M).
    One (B, 2ds) x (2ds, N) product: negligible beside the classifier's (B, H) x (H, N)."""
    import torch

    d2 = torch.addmm(ref_sq[None, :] + (q_shapes * q_shapes).sum(dim=1, keepdim=True), q_shapes, ref_shapes.t(),
                     alpha=-2.0)
    d2.clamp_(min=0.0).div_(ds)  # mean squared distance per window point
    if sigma == "auto":  # 2 sigma_q^2 = max(best / K, floor)
        best = d2.min(dim=1, keepdim=True).values.clamp_(min=MOTION_AUTO_K * MOTION_FLOOR_M2)
        return d2.div_(best.div_(-MOTION_AUTO_K))
    return d2.mul_(-1.0 / (2.0 * float(sigma) ** 2))
