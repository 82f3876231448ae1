"""TrajICL checkpoints: round trip, and one clear UserError per kind of damage."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import save_file

from testbed.errors import UserError
from testbed.predict.trajicl import TrajICL, load_checkpoint, preset, save_checkpoint
from testbed.predict.trajicl.checkpoint import load_tensors, read_checkpoint_header, save_tensors
from trajicl_synthetic import random_batch

@pytest.fixture()
def saved(tmp_path):
    torch.manual_seed(1)
    model = TrajICL(preset("tiny")).eval()
    path = tmp_path / "model.safetensors"
    save_checkpoint(path, model, {"stage": 2, "note": "round trip"})
    return model, path

def test_round_trip_gives_identical_predictions(saved):
    model, path = saved
    loaded, meta = load_checkpoint(path)
    assert meta == {"stage": 2, "note": "round trip"}
    assert loaded.config == model.config and not loaded.training
    batch = random_batch()
    assert torch.equal(loaded(batch).pred, model(batch).pred)
    header = read_checkpoint_header(path)
    assert header["format"] == "trajicl" and header["config"]["d_model"] == 32

def test_missing_and_corrupt_files(tmp_path, saved):
    with pytest.raises(UserError, match="not found"):
        load_checkpoint(tmp_path / "nope.safetensors")
    bad = tmp_path / "garbage.safetensors"
    bad.write_bytes(b"\x00\x01not a checkpoint at all")
    with pytest.raises(UserError, match="garbage.safetensors.*not a readable safetensors"):
        load_checkpoint(bad)
    _, path = saved
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(UserError, match="cut.safetensors"):
        load_checkpoint(cut)

def test_wrong_format_and_version(tmp_path):
    plain = tmp_path / "plain.safetensors"
    save_file({"w": torch.zeros(2)}, str(plain))
    with pytest.raises(UserError, match="not a TrajICL checkpoint"):
        load_checkpoint(plain)
    future = tmp_path / "future.safetensors"
    save_tensors(future, {"w": torch.zeros(2)}, {"format": "trajicl", "format_version": 99, "config": {}})
    with pytest.raises(UserError, match="format_version 99"):
        load_checkpoint(future)

def test_config_mismatch_and_bad_config(tmp_path, saved):
    _, path = saved
    with pytest.raises(UserError, match="d_model"):
        load_checkpoint(path, expect_config=preset("cpu"))
    tensors, header = load_tensors(path)
    header["config"]["d_modle"] = 3
    bad = tmp_path / "badcfg.safetensors"
    save_tensors(bad, tensors, header)
    with pytest.raises(UserError, match="badcfg.safetensors.*unknown TrajICL config field"):
        load_checkpoint(bad)

def test_missing_wrong_shape_and_non_finite_tensors(tmp_path, saved):
    _, path = saved
    tensors, header = load_tensors(path)
    name = "decoder.heads.weight"
    missing = tmp_path / "missing.safetensors"
    save_tensors(missing, {k: v for k, v in tensors.items() if k != name}, header)
    with pytest.raises(UserError, match=f"missing.*{name}"):
        load_checkpoint(missing)
    shaped = tmp_path / "shaped.safetensors"
    save_tensors(shaped, {**tensors, name: torch.zeros(3, 3)}, header)
    with pytest.raises(UserError, match=f"{name}.*shape"):
        load_checkpoint(shaped)
    nan = tmp_path / "nan.safetensors"
    save_tensors(nan, {**tensors, name: torch.full_like(tensors[name], float("nan"))}, header)
    with pytest.raises(UserError, match="NaN"):
        load_checkpoint(nan)

def test_meta_must_be_json(tmp_path):
    with pytest.raises(UserError, match="JSON"):
        save_checkpoint(tmp_path / "x.safetensors", TrajICL(preset("tiny")), {"bad": object()})
