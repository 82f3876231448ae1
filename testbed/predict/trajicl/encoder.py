"""Trajectory encoder (Social-Transmotion style, trajectory only).

Tokens ``(B, N, T, D)`` -> the primary agent's T tokens ``(B, T, D)``:

1. temporal transformer per agent over its T tokens (agents with no valid token are skipped);
2. social transformer over all agents' tokens of a window (N * T tokens); only the primary's T
   outputs are computed in its last layer, since only those are kept.

Agents beyond the last one present anywhere in the batch are cut before attention.
"""

from __future__ import annotations

import torch
from torch import nn

from testbed.predict.trajicl.config import TrajICLConfig
from testbed.predict.trajicl.layers import TransformerStack

__all__ = ["TrajectoryEncoder"]


class TrajectoryEncoder(nn.Module):
    """forward(tokens ``(B, N, T, D)``, token_mask ``(B, N, T)`` bool) -> primary tokens ``(B, T, D)``."""

    def __init__(self, config: TrajICLConfig) -> None:
        super().__init__()
        self.temporal = TransformerStack(config, config.n_temporal_layers)
        self.social = TransformerStack(config, config.n_social_layers)

    def forward(self, tokens: torch.Tensor, token_mask: torch.Tensor) -> torch.Tensor:
        B, N, T, D = tokens.shape
        if B == 0:
            return tokens.new_zeros(0, T, D)
        agent_present = token_mask.any(dim=-1)  # (B, N)
        agent_present[:, 0] = True  # the primary always keeps its slot
        n_used = int(torch.nonzero(agent_present.any(dim=0)).max()) + 1
        tokens, token_mask, agent_present = tokens[:, :n_used], token_mask[:, :n_used], agent_present[:, :n_used]
        N = n_used

        # temporal: one sequence per present agent
        flat = tokens.reshape(B * N, T, D)
        flat_mask = token_mask.reshape(B * N, T)
        rows = torch.nonzero(agent_present.reshape(-1)).squeeze(-1)  # (A,)
        encoded = self.temporal(flat[rows], flat_mask[rows])  # (A, T, D)
        flat = torch.zeros_like(flat).index_copy(0, rows, encoded)  # (B*N, T, D), absent agents 0

        # social: all agents' tokens of one window; the primary's tokens come first
        social_in = flat.view(B, N * T, D)
        social_mask = token_mask.reshape(B, N * T)
        return self.social(social_in, social_mask, n_out=T)  # (B, T, D)
