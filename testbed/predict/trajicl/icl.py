"""In-context predictor: a transformer over [example tokens..., query tokens].

Examples come ordered least similar first, most similar last (next to the query); their tokens
already carry RCPE + SRPE. Attention has no notion of sequence position, so the order in which the
tokens are laid out in memory does not change the result (the similarity order is carried by SRPE);
the query's future tokens are laid out first so that the last layer computes only them.
"""

from __future__ import annotations

import torch
from torch import nn

from testbed.predict.trajicl.config import TrajICLConfig
from testbed.predict.trajicl.layers import TransformerStack

__all__ = ["InContextPredictor"]


class InContextPredictor(nn.Module):
    """forward(query ``(B, T, D)``, query_mask ``(B, T)``, examples ``(B, M, T, D)``, example_mask
    ``(B, M, T)``) -> the query's future tokens ``(B, T_PRED, D)`` after attending to the examples."""

    def __init__(self, config: TrajICLConfig) -> None:
        super().__init__()
        self.t_obs = config.t_obs
        self.stack = TransformerStack(config, config.n_icl_layers)

    def forward(self, query: torch.Tensor, query_mask: torch.Tensor,
                examples: torch.Tensor, example_mask: torch.Tensor) -> torch.Tensor:
        B, T, D = query.shape
        M = examples.shape[1]
        t_pred = T - self.t_obs
        tokens = torch.cat([query[:, self.t_obs:], query[:, :self.t_obs], examples.reshape(B, M * T, D)], dim=1)
        valid = torch.cat([query_mask[:, self.t_obs:], query_mask[:, :self.t_obs],
                           example_mask.reshape(B, M * T)], dim=1)  # (B, T + M*T)
        return self.stack(tokens, valid, n_out=t_pred)  # (B, T_PRED, D)
