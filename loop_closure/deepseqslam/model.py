"""The DeepSeqSLAM network: [descriptor d_t, position p_t] -> one LSTM layer -> N-way place logits.

Chancán & Milford, "DeepSeqSLAM: A Trainable CNN+RNN for Joint Global Description and Sequence-based
Place Recognition" (NeurIPS 2020 ML4AD). The logits of the last step of a window of ``ds`` frames
name the reference place. torch is imported here only (this module is loaded when a DeepSeqSLAM
is built or trained, never by the CLI at start-up).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class ModelConfig:
    """Shape of the network (saved with every checkpoint).

    descriptor_dim: D; position_dim: 0 (no position input) or 2; hidden: LSTM units (paper 512);
    places: N, the number of reference places; input_dropout: dropout on the input features
    (training only; a season-robustness regulariser, 0 = the paper's network).
    """

    descriptor_dim: int
    position_dim: int
    hidden: int
    places: int
    input_dropout: float = 0.0

    def to_json(self) -> dict:
        return asdict(self)


class DeepSeqNet(nn.Module):
    """x: (B, T, D + P) float32 -> logits (B, N) of the last step."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.drop = nn.Dropout(cfg.input_dropout)
        self.lstm = nn.LSTM(cfg.descriptor_dim + cfg.position_dim, cfg.hidden, num_layers=1, batch_first=True)
        self.head = nn.Linear(cfg.hidden, cfg.places)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(self.drop(x))
        return self.head(out[:, -1])


def soft_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy against a target distribution (B, N) (one-hot gives the usual loss)."""
    return -(target * torch.log_softmax(logits, dim=1)).sum(dim=1).mean()
