"""Fine-tuning baselines: early stopping on held-out identities keeps the best weights."""

from __future__ import annotations

import torch

from testbed.predict.trajicl import TrajICL, preset
from testbed.predict.trajicl.finetune import held_out_minade, finetune
from testbed.data.windows import split_by_first_appearance
from trajicl_synthetic import synthetic_windows


def test_early_stopping_keeps_the_best_held_out_weights():
    torch.manual_seed(0)
    model = TrajICL(preset("tiny"))
    ws = synthetic_windows(seed=2, n_scenes=1)[0]
    _, held = split_by_first_appearance(ws, 0.8)
    before = held_out_minade(model, held)
    tuned = finetune(model, ws, steps=400, lr=3e-3, batch_size=16, val_frac=0.2, eval_every=5, patience=2)
    info = tuned.finetune_info
    assert info["held_out_minade"] <= before
    assert abs(held_out_minade(tuned, held) - info["held_out_minade"]) < 1e-5  # the kept weights are the best
    assert info["kept_step"] <= info["steps_run"] <= 400 and info["held_out_windows"] == len(held)
    plain = finetune(model, ws, steps=3, batch_size=8)
    assert plain.finetune_info["steps_run"] == 3 and plain.finetune_info["held_out_minade"] is None
