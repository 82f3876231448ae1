"""Fine-tuning baselines: adapt TrajICL's weights to one scene's pool by backpropagation.

The in-context alternative to these is the whole point of TrajICL; they are the comparison the
paper makes (full fine-tuning, and tuning only the K output heads) on the same pool data. The
fine-tuned copy predicts zero-shot (no examples), as a conventional fine-tuned predictor would.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from testbed.data.windows import WindowSet
from testbed.errors import UserError
from testbed.predict.trajicl.batch import AugmentConfig, collate_windows
from testbed.predict.trajicl.model import TrajICL

__all__ = ["finetune"]


def finetune(model: TrajICL, windows: WindowSet, *, steps: int = 200, lr: float = 3e-4, batch_size: int = 64,
             head_only: bool = False, seed: int = 0) -> TrajICL:
    """A copy of ``model`` trained ``steps`` AdamW steps on ``windows`` (no examples, WTA loss).

    head_only: train only the decoder (the K linear heads); else every weight.
    Augmentation: rotation off (the scene's frame is what is being learned), light noise.
    Returns the copy in eval mode; ``model`` is not changed.
    """
    if len(windows) == 0:
        raise UserError("finetune: no windows to fine-tune on (the pool is empty)")
    if steps < 1 or batch_size < 1 or not lr > 0:
        raise UserError(f"finetune: need steps >= 1, batch_size >= 1, lr > 0 (got {steps}, {batch_size}, {lr})")
    tuned = copy.deepcopy(model)
    tuned.train()
    params = list(tuned.decoder.parameters()) if head_only else list(tuned.parameters())
    for p in tuned.parameters():
        p.requires_grad_(not head_only)
    for p in params:
        p.requires_grad_(True)
    optimizer = torch.optim.AdamW(params, lr=lr, weight_decay=0.0)
    augment = AugmentConfig(rotate=False, noise_std_m=0.01, short_history_prob=0.0, example_drop_prob=0.0)
    torch.manual_seed(seed)
    rng = np.random.default_rng([seed, 7])
    n = len(windows)
    for _ in range(steps):
        rows = rng.integers(0, n, size=min(batch_size, n))
        batch = collate_windows(windows.traj, windows.mask, rows, None, t_obs=windows.t_obs,
                                max_agents=tuned.config.max_agents, augment=augment, rng=rng)
        loss = tuned(batch).loss
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()
    for p in tuned.parameters():
        p.requires_grad_(True)
    return tuned.eval()
