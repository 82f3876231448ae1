"""The TrajICL network (Fujii et al., trajectory prediction with in-context learning).

query window ──embed──encoder──┐
                                ├─ in-context predictor ── K heads ── (B, K, T_PRED, 2) centred [m]
examples ──embed──encoder──(+RCPE +SRPE)┘

The examples go through the same embedding and encoder as the query. Encoder features of examples
depend only on the example window, so a caller may compute them once (``encode_examples``) and pass
them in ``TrajICLBatch.ex_feat``; RCPE and SRPE depend on the query and are added afterwards.

Left out from the paper's figure: other input modalities of Social-Transmotion (pose, boxes).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from testbed.errors import UserError
from testbed.predict.trajicl.batch import TrajICLBatch, mask_neighbour_futures
from testbed.predict.trajicl.config import TrajICLConfig
from testbed.predict.trajicl.decoder import MultiModalDecoder
from testbed.predict.trajicl.embedding import TrajectoryEmbedding
from testbed.predict.trajicl.encoder import TrajectoryEncoder
from testbed.predict.trajicl.icl import InContextPredictor
from testbed.predict.trajicl.position import RelativeContextPositionEncoding, similarity_rank_encoding, slot_ranks

__all__ = ["TrajICL", "TrajICLOutput", "winner_takes_all_loss", "count_parameters"]


@dataclass
class TrajICLOutput:
    """pred: ``(B, K, T_PRED, 2)`` centred futures [m]; loss: WTA loss (scalar) when a target was given."""

    pred: torch.Tensor
    loss: torch.Tensor | None = None


def winner_takes_all_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over samples of the best mode's mean L2 error over the steps [m].

    pred: ``(B, K, T, 2)``; target: ``(B, T, 2)``. Only the best mode of each sample gets a gradient.
    """
    error = torch.linalg.vector_norm(pred - target[:, None], dim=-1).mean(dim=-1)  # (B, K)
    return error.min(dim=1).values.mean()


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


class TrajICL(nn.Module):
    """forward(batch: TrajICLBatch) -> TrajICLOutput."""

    def __init__(self, config: TrajICLConfig) -> None:
        super().__init__()
        self.config = config
        self.embedding = TrajectoryEmbedding(config)
        self.encoder = TrajectoryEncoder(config)
        self.rcpe = RelativeContextPositionEncoding(config) if config.use_rcpe else None
        self.icl = InContextPredictor(config)
        self.decoder = MultiModalDecoder(config)

    def encode_query(self, query: torch.Tensor, query_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """query ``(B, N, T_OBS, 2)`` centred, mask ``(B, N, T_OBS)`` -> target tokens ``(B, T, D)`` and
        their validity ``(B, T)``."""
        n = self.config.max_agents
        tokens, token_mask = self.embedding.embed_query(query[:, :n], query_mask[:, :n])
        return self.encoder(tokens, token_mask), token_mask[:, 0]

    def encode_examples(self, ex_traj: torch.Tensor, ex_mask: torch.Tensor) -> torch.Tensor:
        """Complete windows ``(E, N, T, 2)`` centred on their primaries, mask ``(E, N, T)`` -> primary
        tokens ``(E, T, D)`` (cacheable per pool example: they do not depend on the query).

        Neighbours' future steps are masked here whatever the caller passed (an example is the
        agents' pasts plus the primary's future; :func:`~testbed.predict.trajicl.batch.mask_neighbour_futures`)."""
        n = self.config.max_agents
        if ex_traj.shape[-2] != self.config.t_total:
            raise UserError(f"encode_examples: windows have {ex_traj.shape[-2]} steps, expected {self.config.t_total}")
        ex_mask = mask_neighbour_futures(ex_mask[:, :n], self.config.t_obs)
        tokens, token_mask = self.embedding.embed_full(ex_traj[:, :n], ex_mask)
        return self.encoder(tokens, token_mask)

    def example_features(self, batch: TrajICLBatch) -> torch.Tensor:
        """Encoder features ``(B, M, T, D)`` of the valid example slots (zeros elsewhere)."""
        if batch.ex_feat is not None:
            return batch.ex_feat
        B, M, N, T, _ = batch.ex_traj.shape
        feat = batch.query.new_zeros(B * M, T, self.config.d_model)
        rows = torch.nonzero(batch.ex_valid.reshape(-1)).squeeze(-1)
        if len(rows):
            flat_traj = batch.ex_traj.reshape(B * M, N, T, 2)[rows]
            flat_mask = batch.ex_mask.reshape(B * M, N, T)[rows]
            feat = feat.index_copy(0, rows, self.encode_examples(flat_traj, flat_mask))
        return feat.view(B, M, T, self.config.d_model)

    def predict_from_features(self, query_feat: torch.Tensor, query_token_mask: torch.Tensor,
                              ex_feat: torch.Tensor, ex_rel: torch.Tensor, ex_valid: torch.Tensor) -> torch.Tensor:
        """Encoded query ``(B, T, D)`` + mask ``(B, T)``, example features ``(B, M, T, D)``, ex_rel
        ``(B, M, 2)`` [m], ex_valid ``(B, M)`` -> futures ``(B, K, T_PRED, 2)`` centred [m]."""
        B, M = ex_valid.shape
        T = query_feat.shape[1]
        if M:
            offset = torch.zeros_like(ex_feat[:, :, 0])  # (B, M, D)
            if self.rcpe is not None:
                offset = offset + self.rcpe(ex_rel)
            if self.config.use_srpe:
                offset = offset + similarity_rank_encoding(slot_ranks(M, ex_valid.device), self.config.d_model)
            ex_feat = ex_feat + offset[:, :, None]
        ex_token_mask = ex_valid[:, :, None].expand(B, M, T)
        future = self.icl(query_feat, query_token_mask, ex_feat, ex_token_mask)  # (B, T_PRED, D)
        return self.decoder(future)

    def forward(self, batch: TrajICLBatch) -> TrajICLOutput:
        query_feat, query_token_mask = self.encode_query(batch.query, batch.query_mask)
        pred = self.predict_from_features(query_feat, query_token_mask, self.example_features(batch),
                                          batch.ex_rel, batch.ex_valid)
        loss = None if batch.target is None else winner_takes_all_loss(pred, batch.target)
        return TrajICLOutput(pred=pred, loss=loss)
