"""What an in-context example is: the agents' pasts plus the PRIMARY agent's future.

TrajICL's examples (paper, Sec. 3) are windows of a scene with the primary agent's ground-truth
future; the neighbours' future tokens are masked. Keeping the neighbours' futures would hand the
model what other people did after the example's present, which for a recent example can be the
query person's own future. Every path that gives examples to a model (training batches, the online
pool, the offline evaluations) goes through :func:`mask_neighbour_futures`, and
``TrajICL.encode_examples`` applies it once more to whatever it is given.
"""

from __future__ import annotations

import numpy as np

from testbed import T_OBS

__all__ = ["mask_neighbour_futures", "NEIGHBOUR_FUTURES_META_KEY", "trained_with_masked_neighbour_futures"]

NEIGHBOUR_FUTURES_META_KEY = "example_neighbour_futures"
"""Checkpoint meta key: ``"masked"`` for models trained on examples as defined here; checkpoints
without it (trained before the masking) saw the neighbours' futures in their examples."""


def mask_neighbour_futures(mask, t_obs: int = T_OBS):
    """A copy of the example mask ``(..., N, T)`` (numpy or torch bool) with the neighbours'
    (agents 1..N-1) future steps ``t_obs..T-1`` set False; the primary (agent 0) keeps its window."""
    out = mask.clone() if hasattr(mask, "clone") else np.array(mask, dtype=bool, copy=True)
    out[..., 1:, t_obs:] = False
    return out


def trained_with_masked_neighbour_futures(meta: dict) -> bool:
    """Whether a checkpoint's meta says its examples had the neighbours' futures masked in training."""
    return meta.get(NEIGHBOUR_FUTURES_META_KEY) == "masked"
