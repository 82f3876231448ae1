"""Position encodings of in-context examples, added to every token of an example.

RCPE (relative context position encoding): a small MLP of the example primary's last observed
position relative to the target's [m]; each example is centred on its own primary, so without it
the predictor could not tell where the example happened relative to the query.

SRPE (similarity rank position encoding): the sinusoidal encoding of Vaswani et al. (2017) of the
example's similarity rank, 0 for the most similar (the slot next to the query).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from testbed.predict.trajicl.config import TrajICLConfig

__all__ = ["RelativeContextPositionEncoding", "similarity_rank_encoding", "slot_ranks"]


class RelativeContextPositionEncoding(nn.Module):
    """ex_rel ``(B, M, 2)`` [m] -> ``(B, M, D)`` (Linear -> LeakyReLU -> Linear of ex_rel / scale)."""

    def __init__(self, config: TrajICLConfig) -> None:
        super().__init__()
        self.scale = config.rcpe_scale_m
        self.hidden = nn.Linear(2, config.rcpe_hidden)
        self.out = nn.Linear(config.rcpe_hidden, config.d_model)

    def forward(self, ex_rel: torch.Tensor) -> torch.Tensor:
        return self.out(F.leaky_relu(self.hidden(ex_rel / self.scale)))


def similarity_rank_encoding(rank: torch.Tensor, d_model: int) -> torch.Tensor:
    """Sinusoidal encoding ``(..., D)`` of integer ranks ``(...)``: sin on even, cos on odd features."""
    half = torch.arange(0, d_model, 2, device=rank.device, dtype=torch.float32)  # (D/2,)
    freq = torch.exp(-math.log(10000.0) * half / d_model)  # (D/2,)
    angle = rank.to(torch.float32)[..., None] * freq  # (..., D/2)
    return torch.stack([angle.sin(), angle.cos()], dim=-1).flatten(-2)  # (..., D)


def slot_ranks(num_slots: int, device: torch.device | None = None) -> torch.Tensor:
    """Similarity rank of each example slot ``(M,)``: slot M-1 (next to the query) has rank 0."""
    return torch.arange(num_slots - 1, -1, -1, device=device)
