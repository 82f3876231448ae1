"""Long runs in several sittings: checkpoints as training goes, SIGTERM / SIGINT, ``--resume``."""

from __future__ import annotations

import csv
import os
import signal

import pytest
import torch

import testbed.predict.trajicl.train as train_module
from testbed.cli import main
from testbed.errors import UserError
from testbed.predict.trajicl import TrajICL, load_checkpoint, preset
from testbed.predict.trajicl.model import count_parameters
from testbed.predict.trajicl.train import StageConfig, TrainConfig, load_run_config, train
from trajicl_synthetic import synthetic_windows


def _config(**overrides) -> TrainConfig:
    base = dict(model=preset("tiny", dropout=0.1),  # dropout: the torch RNG must resume too
                stage1=StageConfig(steps=12, batch_size=8, warmup_steps=3),
                stage2=StageConfig(steps=10, batch_size=4, warmup_steps=3, num_examples=3),
                checkpoint_every=5, log_every=3, val_groups=1, val_queries=16, seed=4, progress=False)
    base.update(overrides)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def data():
    return synthetic_windows(seed=13, n_scenes=3)


def _losses(out):
    rows = list(csv.DictReader((out / "log.csv").open()))
    return [(r["stage"], r["step"], r["loss"], r["val_minade"]) for r in rows]


def _same_weights(a, b):
    x, _ = load_checkpoint(a)
    y, _ = load_checkpoint(b)
    for (name, p), (_, q) in zip(x.state_dict().items(), y.state_dict().items()):
        assert torch.equal(p, q), name


def test_medium_preset_size():
    n = count_parameters(TrajICL(preset("medium")))
    assert 1_000_000 <= n <= 1_500_000, n
    assert preset("medium").max_agents == 16 and preset("medium").n_icl_layers > preset("cpu").n_icl_layers


def test_interrupted_run_resumes_to_the_uninterrupted_one(data, tmp_path, monkeypatch):
    cfg = _config()
    handler_before = signal.getsignal(signal.SIGTERM)
    full = train(cfg, data, tmp_path / "full")
    part = tmp_path / "part"
    # sitting 1: stops inside stage 1 (step 7, between two checkpoints)
    assert not train(cfg, data, part, stop_after=7).complete
    # sitting 2: SIGTERM during stage-2 step 4 (the step is finished, then the state saved)
    lr_at = train_module.lr_at

    def signalling(stage, step):
        if stage is cfg.stage2 and step == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return lr_at(stage, step)

    monkeypatch.setattr(train_module, "lr_at", signalling)
    second = train(cfg, data, part)
    assert not second.complete and second.interrupted == "SIGTERM"
    assert load_checkpoint(part / "latest.safetensors")[1]["step"] == 4
    monkeypatch.setattr(train_module, "lr_at", lr_at)
    # sitting 3: to the end
    last = train(cfg, data, part)
    assert last.complete and last.interrupted is None
    _same_weights(full.checkpoint, last.checkpoint)
    _same_weights(full.stage_checkpoints[1], last.stage_checkpoints[1])
    assert _losses(tmp_path / "full") == _losses(part)  # every log row, same loss, same validation
    assert signal.getsignal(signal.SIGTERM) is handler_before  # handlers restored


def test_resume_refuses_other_settings(data, tmp_path):
    cfg = _config()
    assert not train(cfg, data, tmp_path, stop_after=3).complete
    with pytest.raises(UserError, match=r"run.json.*other settings.*seed"):
        train(_config(seed=5), data, tmp_path, stop_after=1)
    assert load_run_config(tmp_path) == cfg
    with pytest.raises(UserError, match="no training run to resume"):
        load_run_config(tmp_path / "nothing")


def test_cli_resume_on_a_generated_dataset(tmp_path, capsys):
    data = tmp_path / "data"
    assert main(["generate", str(data), "--scenes", "3", "--duration", "20", "--warmup", "4", "--exports", "none",
                 "--backend", "serial", "--no-progress"]) == 0
    out = tmp_path / "run"
    common = ["--preset", "tiny", "--val-layouts", "1", "--steps", "3", "3", "--stream-shards", "1",
              "--checkpoint-every", "2"]
    assert main(["train", "--data", str(data), "--out", str(out), *common]) == 0
    ref = load_checkpoint(out / "trajicl.safetensors")[0]
    # the same run, stopped after 4 steps through the Python API, then resumed by the CLI
    cfg = load_run_config(out)
    out2 = tmp_path / "run2"
    out2.mkdir()
    (out2 / "layouts.json").write_text((out / "layouts.json").read_text())
    from testbed.data.dataset import Dataset
    assert not train(cfg, Dataset(data), out2, stop_after=4).complete
    capsys.readouterr()
    assert main(["train", "--out", str(out2), "--resume"]) == 0
    again = load_checkpoint(out2 / "trajicl.safetensors")[0]
    for (name, p), (_, q) in zip(ref.state_dict().items(), again.state_dict().items()):
        assert torch.equal(p, q), name
    assert main(["train", "--out", str(out2), "--resume", "--preset", "cpu"]) == 2
    assert "drop --preset" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "none"), "--resume"]) == 2
