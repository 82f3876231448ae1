"""Model input: the TrajICLBatch tensors, and their collation (with augmentation) from window rows.

Examples (the paper's definition): the past of every agent of the example window plus the future of
its PRIMARY agent only; neighbours' future tokens are masked (:func:`mask_neighbour_futures`), so an
example never carries what the neighbours did after the example's present (which could be the
query person's own future).

Frames: windows come in the WORLD frame [m]; a query is centred on its primary's last observed
position (step T_OBS-1), each example on ITS OWN primary's last observed position, and ``ex_rel`` is
the example primary's last observed position minus the target's. Examples are ordered least similar
first, most similar last; empty slots (``ex_valid`` False) come first.

Augmentation (training only, all draws from one ``np.random.Generator``):

- rotation: one angle per query, shared by its examples (their centred frames and ex_rel rotate by
  the same angle, as if the whole scene were rotated about the target);
- noise: Gaussian noise [m] on the observed query past and on the example windows (the target
  future stays clean; the origin is the noisy last observation, as at run time);
- short history: with some probability only the last h steps of the target's past stay observed;
- example-count dropout: with some probability the k least similar examples are dropped,
  k uniform in 1..M (k = M leaves the query without examples).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from testbed import T_OBS
from testbed.errors import UserError
from testbed.predict.examples import mask_neighbour_futures

__all__ = ["TrajICLBatch", "AugmentConfig", "collate_windows", "drop_least_similar", "mask_neighbour_futures"]



@dataclass
class TrajICLBatch:
    """Tensors of B queries with M in-context examples each (M may be 0).

    query:      ``(B, N, T_OBS, 2)`` float32 centred [m]; agent 0 is the target.
    query_mask: ``(B, N, T_OBS)`` bool, True = observed (agents with no True are padding).
    ex_traj:    ``(B, M, N, T, 2)`` float32, each example centred on its own primary [m];
                may be None when ``ex_feat`` is given.
    ex_mask:    ``(B, M, N, T)`` bool (None with ``ex_feat``).
    ex_rel:     ``(B, M, 2)`` float32 [m], example primary's last observed position minus the target's.
    ex_valid:   ``(B, M)`` bool, False = empty slot.
    target:     ``(B, T_PRED, 2)`` float32 centred future of the target [m], optional (for the loss).
    ex_feat:    ``(B, M, T, D)`` float32 precomputed encoder features of the examples, optional
                (see TrajICL.encode_examples); when given the examples are not re-encoded.
    """

    query: torch.Tensor
    query_mask: torch.Tensor
    ex_traj: torch.Tensor | None
    ex_mask: torch.Tensor | None
    ex_rel: torch.Tensor
    ex_valid: torch.Tensor
    target: torch.Tensor | None = None
    ex_feat: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.query.shape[0]

    @property
    def num_examples(self) -> int:
        return self.ex_valid.shape[1]

    def to(self, device: torch.device | str) -> "TrajICLBatch":
        moved = {f.name: (None if getattr(self, f.name) is None else getattr(self, f.name).to(device))
                 for f in fields(self)}
        return TrajICLBatch(**moved)

    def validate(self, t_total: int | None = None) -> None:
        """Raise UserError naming the field whose shape or dtype breaks the contract."""
        B, N, t_obs, _ = _shape("query", self.query, 4, last=2)
        M = self.ex_valid.shape[1] if self.ex_valid.ndim == 2 else -1
        _expect("query_mask", self.query_mask, (B, N, t_obs), torch.bool)
        _expect("ex_valid", self.ex_valid, (B, M), torch.bool)
        _expect("ex_rel", self.ex_rel, (B, M, 2), torch.float32)
        if self.ex_feat is not None:
            _shape("ex_feat", self.ex_feat, 4)
            if self.ex_feat.shape[:2] != (B, M):
                raise UserError(f"TrajICLBatch.ex_feat has shape {tuple(self.ex_feat.shape)}, expected ({B}, {M}, T, D)")
        else:
            if self.ex_traj is None or self.ex_mask is None:
                raise UserError("TrajICLBatch needs ex_traj and ex_mask (or ex_feat)")
            _, _, n_ex, t, _ = _shape("ex_traj", self.ex_traj, 5, last=2)
            if self.ex_traj.shape[:2] != (B, M):
                raise UserError(f"TrajICLBatch.ex_traj has shape {tuple(self.ex_traj.shape)}, expected ({B}, {M}, N, T, 2)")
            if t_total is not None and t != t_total:
                raise UserError(f"TrajICLBatch.ex_traj has {t} steps, expected {t_total}")
            _expect("ex_mask", self.ex_mask, (B, M, n_ex, t), torch.bool)
        if self.target is not None:
            _shape("target", self.target, 3, last=2)
            if self.target.shape[0] != B:
                raise UserError(f"TrajICLBatch.target has shape {tuple(self.target.shape)}, expected ({B}, T_PRED, 2)")


def _shape(name: str, x: torch.Tensor, ndim: int, last: int | None = None) -> tuple[int, ...]:
    if not isinstance(x, torch.Tensor) or x.ndim != ndim or (last is not None and x.shape[-1] != last):
        got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
        raise UserError(f"TrajICLBatch.{name}: expected a {ndim}-d tensor" + (f" ending in {last}" if last else "")
                        + f", got {got}")
    if x.dtype != torch.float32:
        raise UserError(f"TrajICLBatch.{name}: expected float32, got {x.dtype}")
    return tuple(x.shape)


def _expect(name: str, x: torch.Tensor, shape: tuple[int, ...], dtype: torch.dtype) -> None:
    if not isinstance(x, torch.Tensor) or tuple(x.shape) != shape or x.dtype != dtype:
        got = (tuple(x.shape), x.dtype) if isinstance(x, torch.Tensor) else type(x).__name__
        raise UserError(f"TrajICLBatch.{name}: expected shape {shape} {dtype}, got {got}")


@dataclass(frozen=True)
class AugmentConfig:
    """Training augmentation (see the module docstring).

    rotate: random rotation in [0, 2 pi) per query, shared with its examples.
    noise_std_m: standard deviation [m] of the observation noise (0 disables).
    short_history_prob: probability that the target keeps only its last h observed steps,
        h uniform in min_history..T_OBS-1.
    min_history: fewest observed target steps left by short-history masking (>= 1).
    example_drop_prob: probability of dropping the k least similar examples, k uniform in 1..M.
    """

    rotate: bool = True
    noise_std_m: float = 0.02
    short_history_prob: float = 0.15
    min_history: int = 2
    example_drop_prob: float = 0.3

    def __post_init__(self) -> None:
        if self.noise_std_m < 0:
            raise UserError(f"AugmentConfig.noise_std_m must be >= 0 [m], got {self.noise_std_m}")
        for name in ("short_history_prob", "example_drop_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UserError(f"AugmentConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.min_history < 1:
            raise UserError(f"AugmentConfig.min_history must be >= 1, got {self.min_history}")


def drop_least_similar(ex_valid: np.ndarray, n_drop: np.ndarray) -> np.ndarray:
    """Mark the ``n_drop[b]`` least similar valid examples of each query invalid.

    ex_valid: ``(B, M)`` bool, slots ordered least..most similar; n_drop: ``(B,)`` int. Returns ``(B, M)``.
    """
    order = np.cumsum(ex_valid, axis=1)  # 1 for the least similar valid example, ...
    return ex_valid & (order > n_drop[:, None])


def _rotation(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2).astype(np.float32)  # (B, 2, 2)


def collate_windows(traj: np.ndarray, mask: np.ndarray, query_rows: np.ndarray,
                    example_rows: np.ndarray | None = None, *, t_obs: int = T_OBS, max_agents: int | None = None,
                    augment: AugmentConfig | None = None, rng: np.random.Generator | None = None,
                    with_target: bool = True) -> TrajICLBatch:
    """Build a batch from rows of window arrays (e.g. ``WindowSet.traj`` / ``.mask``).

    traj: ``(W, N, T, 2)`` world [m]; mask: ``(W, N, T)`` bool, agent 0 of each row fully observed.
    query_rows: ``(B,)`` row indices of the queries. example_rows: ``(B, M)`` row indices of each
    query's examples ordered least..most similar, -1 = empty slot (None or M = 0: no examples).
    max_agents: keep agent slots 0..max_agents-1 only (neighbours are nearest first).
    augment + rng: training augmentation; without ``augment`` the batch is the plain data.
    """
    if traj.ndim != 4 or traj.shape[-1] != 2 or mask.shape != traj.shape[:3]:
        raise UserError(f"collate_windows: traj {traj.shape} / mask {mask.shape} are not (W, N, T, 2) / (W, N, T)")
    if augment is not None and rng is None:
        raise UserError("collate_windows: augmentation needs an explicit rng (np.random.Generator)")
    query_rows = np.asarray(query_rows, dtype=np.int64)
    B = len(query_rows)
    example_rows = np.full((B, 0), -1, np.int64) if example_rows is None else np.asarray(example_rows, np.int64)
    if example_rows.shape[0] != B or example_rows.ndim != 2:
        raise UserError(f"collate_windows: example_rows has shape {example_rows.shape}, expected ({B}, M)")
    M = example_rows.shape[1]
    n_keep = traj.shape[1] if max_agents is None else min(max_agents, traj.shape[1])

    q_traj = traj[query_rows, :n_keep].astype(np.float32)  # (B, N, T, 2)
    q_mask = mask[query_rows, :n_keep].copy()  # (B, N, T)
    ex_valid = example_rows >= 0  # (B, M)
    e_traj = traj[np.maximum(example_rows, 0), :n_keep].astype(np.float32)  # (B, M, N, T, 2)
    e_mask = mask_neighbour_futures(mask[np.maximum(example_rows, 0), :n_keep] & ex_valid[:, :, None, None],
                                    t_obs)  # (B, M, N, T), neighbours' futures masked
    target_world = q_traj[:, 0, t_obs:].copy()  # (B, T_PRED, 2), clean

    past, past_mask = q_traj[:, :, :t_obs], q_mask[:, :, :t_obs]
    if augment is not None and augment.noise_std_m > 0:
        past = past + rng.normal(0.0, augment.noise_std_m, past.shape).astype(np.float32)
        e_traj = e_traj + rng.normal(0.0, augment.noise_std_m, e_traj.shape).astype(np.float32)
    origin = past[:, 0, t_obs - 1]  # (B, 2) target's last observed position
    e_origin = e_traj[:, :, 0, t_obs - 1]  # (B, M, 2)
    query = past - origin[:, None, None]
    ex_centred = e_traj - e_origin[:, :, None, None]
    ex_rel = e_origin - origin[:, None]
    target = target_world - origin[:, None]

    if augment is not None:
        if augment.rotate:
            rot = _rotation(rng.uniform(0.0, 2 * np.pi, B))  # (B, 2, 2)
            query = np.einsum("bij,bntj->bnti", rot, query)
            ex_centred = np.einsum("bij,bmntj->bmnti", rot, ex_centred)
            ex_rel = np.einsum("bij,bmj->bmi", rot, ex_rel)
            target = np.einsum("bij,btj->bti", rot, target)
        short = rng.random(B) < augment.short_history_prob
        lo = min(augment.min_history, t_obs - 1)
        keep = rng.integers(lo, t_obs, B)  # observed steps left, lo..T_OBS-1
        steps = np.arange(t_obs)
        hidden = short[:, None] & (steps[None] < (t_obs - keep)[:, None])  # (B, T_OBS)
        past_mask = past_mask.copy()
        past_mask[:, 0] &= ~hidden
        if M:
            drop = rng.random(B) < augment.example_drop_prob
            n_drop = np.where(drop, rng.integers(1, M + 1, B), 0)
            ex_valid = drop_least_similar(ex_valid, n_drop)
            e_mask &= ex_valid[:, :, None, None]

    query = np.where(past_mask[..., None], query, 0.0).astype(np.float32)
    ex_centred = np.where(e_mask[..., None], ex_centred, 0.0).astype(np.float32)
    ex_rel = np.where(ex_valid[..., None], ex_rel, 0.0).astype(np.float32)
    return TrajICLBatch(
        query=torch.from_numpy(np.ascontiguousarray(query)),
        query_mask=torch.from_numpy(np.ascontiguousarray(past_mask)),
        ex_traj=torch.from_numpy(np.ascontiguousarray(ex_centred)),
        ex_mask=torch.from_numpy(np.ascontiguousarray(e_mask)),
        ex_rel=torch.from_numpy(np.ascontiguousarray(ex_rel)),
        ex_valid=torch.from_numpy(np.ascontiguousarray(ex_valid)),
        target=torch.from_numpy(np.ascontiguousarray(target.astype(np.float32))) if with_target else None,
    )
