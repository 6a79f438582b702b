"""NetVLAD pooling (Arandjelovic et al., CVPR 2016) as a torch layer, for users with weights.

Feature map (B, D, H, W) -> soft-assign every local feature to K clusters (1x1 conv + softmax),
sum the residuals to each centroid, intra-normalise per cluster, flatten, L2-normalise:
(B, K * D). Load trained weights with ``load_state_dict`` (keys ``centroids``,
``assign.weight``, ``assign.bias``) or ``NetVLAD.from_checkpoint``; ``init_from_features``
gives the usual k-means initialisation. Importing this module imports torch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


class NetVLAD(nn.Module):
    """clusters: K; dim: D (channels of the incoming feature map); alpha: assignment sharpness
    used by ``init_from_features``; normalize_input: L2 each local feature first (as the paper)."""

    def __init__(self, clusters: int = 64, dim: int = 512, alpha: float = 100.0, normalize_input: bool = True) -> None:
        super().__init__()
        if clusters < 1 or dim < 1:
            raise ValueError(f"NetVLAD needs clusters >= 1 and dim >= 1, got {clusters}, {dim}")
        self.clusters, self.dim, self.alpha = int(clusters), int(dim), float(alpha)
        self.normalize_input = bool(normalize_input)
        self.assign = nn.Conv2d(dim, clusters, kernel_size=1, bias=True)
        self.centroids = nn.Parameter(torch.rand(clusters, dim))

    @property
    def output_dim(self) -> int:
        return self.clusters * self.dim

    def init_from_features(self, features: np.ndarray | torch.Tensor, seed: int = 0) -> None:
        """k-means centroids from local features (M, D), and the matching assignment layer."""
        from sklearn.cluster import KMeans

        x = torch.as_tensor(np.asarray(features), dtype=torch.float32)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"NetVLAD init: features must be (M, {self.dim}), got {tuple(x.shape)}")
        if self.normalize_input:
            x = F.normalize(x, dim=1)
        km = KMeans(self.clusters, n_init=1, random_state=seed).fit(x.numpy())
        c = torch.as_tensor(km.cluster_centers_, dtype=torch.float32)
        with torch.no_grad():
            self.centroids.copy_(c)
            # Soft assignment ~ softmax(alpha * (2 c.x - |c|^2)), as in the paper's initialisation.
            self.assign.weight.copy_((2.0 * self.alpha * c)[:, :, None, None])
            self.assign.bias.copy_(-self.alpha * (c * c).sum(dim=1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, D, H, W) -> (B, K * D), each row unit L2 norm."""
        if x.ndim != 4 or x.shape[1] != self.dim:
            raise ValueError(f"NetVLAD expects (B, {self.dim}, H, W), got {tuple(x.shape)}")
        if self.normalize_input:
            x = F.normalize(x, dim=1)
        b = x.shape[0]
        soft = F.softmax(self.assign(x).view(b, self.clusters, -1), dim=1)  # (B, K, HW)
        feats = x.view(b, self.dim, -1)  # (B, D, HW)
        # sum_i a_k(x_i) (x_i - c_k) = (A X^T)_k - (sum_i a_k(x_i)) c_k
        vlad = torch.bmm(soft, feats.transpose(1, 2)) - soft.sum(dim=2, keepdim=True) * self.centroids[None]
        vlad = F.normalize(vlad, dim=2)  # intra-normalisation
        return F.normalize(vlad.reshape(b, -1), dim=1)

    @classmethod
    def from_checkpoint(cls, path: str | Path, clusters: int, dim: int, key: str | None = None) -> "NetVLAD":
        """Load user weights (a state dict, optionally nested under ``key``, e.g. 'pool')."""
        state = torch.load(Path(path), map_location="cpu", weights_only=True)
        if key:
            prefix = key.rstrip(".") + "."
            state = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        layer = cls(clusters, dim)
        missing, unexpected = layer.load_state_dict(state, strict=False)
        if missing:
            raise ValueError(f"{path}: NetVLAD weights missing {missing} (found {sorted(state)[:8]} ...)")
        return layer
