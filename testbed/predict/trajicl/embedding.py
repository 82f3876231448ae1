"""Token embedding: positions -> D-dimensional tokens, one per agent and time step.

A window has T = T_OBS + T_PRED tokens per agent. Observed steps embed their centred position
through one Linear(2 -> D). For a query the future is unknown: each agent's future tokens embed its
last observed position (0 for the target, which is the origin of the centred frame) plus a learnable
query embedding. Examples embed their ground-truth futures. A learnable temporal position embedding
over the T tokens is added to every agent's tokens.
"""

from __future__ import annotations

import torch
from torch import nn

from testbed.predict.trajicl.config import TrajICLConfig

__all__ = ["TrajectoryEmbedding", "last_observed"]


def last_observed(past: torch.Tensor, past_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each agent's last observed position and whether it was observed at all.

    past: ``(..., T_OBS, 2)`` [m]; past_mask: ``(..., T_OBS)`` bool.
    Returns ``(..., 2)`` positions (0 for never-observed agents) and ``(...)`` bool presence.
    """
    t_obs = past_mask.shape[-1]
    steps = torch.arange(t_obs, device=past_mask.device)
    last = torch.where(past_mask, steps, -1).amax(dim=-1)  # (...)
    present = last >= 0
    index = last.clamp(min=0)[..., None, None].expand(*last.shape, 1, 2)
    position = torch.gather(past, -2, index).squeeze(-2)  # (..., 2)
    return torch.where(present[..., None], position, 0.0), present


class TrajectoryEmbedding(nn.Module):
    """Positions ``(..., N, T, 2)`` -> tokens ``(..., N, T, D)`` with a boolean token mask."""

    def __init__(self, config: TrajICLConfig) -> None:
        super().__init__()
        self.t_obs, self.t_pred = config.t_obs, config.t_pred
        self.scale = config.coord_scale_m
        self.position = nn.Linear(2, config.d_model)
        self.query_token = nn.Parameter(torch.zeros(config.d_model))
        self.temporal_position = nn.Parameter(torch.zeros(config.t_total, config.d_model))
        nn.init.normal_(self.query_token, std=0.02)
        nn.init.normal_(self.temporal_position, std=0.02)

    def embed_query(self, past: torch.Tensor, past_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Tokens of windows whose future is to be predicted.

        past: ``(B, N, T_OBS, 2)`` centred [m]; past_mask: ``(B, N, T_OBS)`` bool, True = observed.
        Returns tokens ``(B, N, T, D)`` and token mask ``(B, N, T)`` (future tokens are valid for every
        agent observed at least once).
        """
        last, present = last_observed(past, past_mask)  # (B, N, 2), (B, N)
        past = torch.where(past_mask[..., None], past, 0.0)
        future = last[..., None, :].expand(*last.shape[:-1], self.t_pred, 2)  # (B, N, T_PRED, 2)
        tokens = self.position(torch.cat([past, future], dim=-2) / self.scale)  # (B, N, T, D)
        is_future = torch.arange(self.t_obs + self.t_pred, device=past.device) >= self.t_obs  # (T,)
        tokens = tokens + is_future[:, None] * self.query_token + self.temporal_position
        future_mask = present[..., None].expand(*present.shape, self.t_pred)
        return tokens, torch.cat([past_mask, future_mask], dim=-1)

    def embed_full(self, traj: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Tokens of complete windows (in-context examples): past and ground-truth future.

        traj: ``(E, N, T, 2)`` centred [m]; mask: ``(E, N, T)`` bool. Returns ``(E, N, T, D)``, ``(E, N, T)``.
        """
        traj = torch.where(mask[..., None], traj, 0.0)
        return self.position(traj / self.scale) + self.temporal_position, mask
