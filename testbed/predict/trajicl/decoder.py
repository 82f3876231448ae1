"""Multi-modal decoder: K linear heads on the query's future tokens -> K futures, centred [m]."""

from __future__ import annotations

import torch
from torch import nn

from testbed.predict.trajicl.config import TrajICLConfig

__all__ = ["MultiModalDecoder"]


class MultiModalDecoder(nn.Module):
    """future tokens ``(B, T_PRED, D)`` -> positions ``(B, K, T_PRED, 2)`` in the centred frame.

    The K heads Linear(D -> 2) are stored as one Linear(D -> 2K) (the same function, one matmul).
    """

    def __init__(self, config: TrajICLConfig) -> None:
        super().__init__()
        self.k = config.k_modes
        self.scale = config.coord_scale_m
        self.heads = nn.Linear(config.d_model, 2 * config.k_modes)

    def forward(self, future_tokens: torch.Tensor) -> torch.Tensor:
        B, T, _ = future_tokens.shape
        out = self.heads(future_tokens).view(B, T, self.k, 2).transpose(1, 2)  # (B, K, T_PRED, 2)
        return out * self.scale
