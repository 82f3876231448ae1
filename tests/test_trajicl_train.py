"""TrajICL training: example eligibility, a tiny end-to-end run that learns, resume, determinism."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from testbed.errors import UserError
from testbed.predict.trajicl import load_checkpoint, preset
from testbed.predict.trajicl.batch import AugmentConfig
from testbed.predict.trajicl.train import (StageConfig, TrainConfig, load_train_config, lr_at,
                                           select_training_examples, train)
from trajicl_synthetic import synthetic_windows


def _config(**overrides) -> TrainConfig:
    base = dict(model=preset("tiny"),
                stage1=StageConfig(steps=60, batch_size=32, lr=3e-3, warmup_steps=5),
                stage2=StageConfig(steps=20, batch_size=8, lr=1e-3, warmup_steps=5, num_examples=4),
                augment=AugmentConfig(noise_std_m=0.01), checkpoint_every=30, log_every=10, val_groups=1,
                val_queries=32, seed=7, progress=False)
    base.update(overrides)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def data():
    return synthetic_windows(seed=11, n_scenes=3)


def test_examples_come_from_the_same_scene_and_never_overlap_the_future(data):
    ws = data[0]
    group = np.r_[np.zeros(len(ws), np.int64), np.ones(len(data[1]), np.int64)]
    past = np.concatenate([ws.primary_past, data[1].primary_past])
    t0 = np.r_[ws.t0, data[1].t0]
    for rule in ("no_future_overlap", "causal"):
        ex = select_training_examples(past, t0, group, 6, t_obs=9, t_total=21, rule=rule)
        q, slot = np.nonzero(ex >= 0)
        e = ex[q, slot]
        assert (group[e] == group[q]).all() and (e != q).all()
        start = t0[e] - t0[q]
        if rule == "causal":
            assert (start + 20 <= 8).all()  # finished by the query's last observed step
        else:
            assert ((start + 20 < 9) | (start > 20)).all()  # no step within the query's future
        filled = ex >= 0
        assert (np.diff(filled.astype(int), axis=1) >= 0).all()  # empty slots first
    # the ordering is least..most similar: compare with brute force on one query
    from testbed.predict.selection import stes_scores
    rows = np.nonzero(group == 0)[0]
    qi = rows[len(rows) // 2]
    ex = select_training_examples(past, t0, group, 6, t_obs=9, t_total=21)
    s = stes_scores(past[qi:qi + 1], past[rows])[0]
    dt = t0[rows] - t0[qi]
    s[~((dt <= -12) | (dt >= 21))] = -np.inf
    chosen = ex[qi][ex[qi] >= 0]
    assert np.all(np.diff(s[np.searchsorted(rows, chosen)]) >= 0)
    assert s[np.searchsorted(rows, chosen)].min() >= np.sort(s)[-len(chosen)]


def test_lr_schedule_warms_up_and_decays():
    stage = StageConfig(steps=100, lr=1e-3, warmup_steps=10, min_lr_ratio=0.1)
    lrs = [lr_at(stage, s) for s in range(100)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[9:], lrs[10:])) and lrs[-1] >= 1e-4 * 0.999


def test_tiny_training_learns_and_writes_its_files(data, tmp_path):
    result = train(_config(), data, tmp_path)
    assert result.complete
    for name in ("stage1.safetensors", "stage2.safetensors", "trajicl.safetensors", "log.csv", "loss.png"):
        assert (tmp_path / name).exists(), name
    rows = list(csv.DictReader((tmp_path / "log.csv").open()))
    s1 = [float(r["loss"]) for r in rows if r["stage"] == "1" and r["loss"]]
    assert s1[-1] < 0.6 * s1[0], s1  # the loss goes down
    model, meta = load_checkpoint(result.checkpoint)
    assert meta["stage"] == 2 and meta["num_parameters"] == result.num_parameters
    assert meta["train_config"]["stage2"]["num_examples"] == 4
    assert result.val[2]["minade"] < 1.0 and result.val[2]["minfde"] > 0


def test_resume_continues_bit_for_bit(data, tmp_path):
    cfg = _config(stage1=StageConfig(steps=20, batch_size=8, warmup_steps=3),
                  stage2=StageConfig(steps=10, batch_size=4, warmup_steps=3, num_examples=3),
                  checkpoint_every=10, val_groups=0)
    full = train(cfg, data, tmp_path / "full")
    part = train(cfg, data, tmp_path / "part", stop_after=25)  # mid stage 2 (state saved at step 5)
    assert not part.complete and (tmp_path / "part" / "stage1.safetensors").exists()
    resumed = train(cfg, data, tmp_path / "part")
    a, _ = load_checkpoint(full.checkpoint)
    b, _ = load_checkpoint(resumed.checkpoint)
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), name
    log = list(csv.DictReader((tmp_path / "part" / "log.csv").open()))
    steps = [(r["stage"], r["step"]) for r in log if r["loss"]]
    assert len(steps) == len(set(steps))  # no duplicated rows after the resume


def test_freeze_encoder_stage_trains_only_the_in_context_part(data, tmp_path):
    cfg = _config(stage1=StageConfig(steps=5, batch_size=8, warmup_steps=2),
                  stage2=StageConfig(steps=5, batch_size=8, warmup_steps=2, num_examples=3, freeze_encoder=True),
                  val_groups=0)
    result = train(cfg, data, tmp_path)
    s1, _ = load_checkpoint(result.stage_checkpoints[1])
    s2, _ = load_checkpoint(result.stage_checkpoints[2])
    for name, x in s1.state_dict().items():
        same = torch.equal(x, s2.state_dict()[name])
        assert same == name.startswith(("embedding.", "encoder.")), name


def test_examples_without_gradient_change_only_what_the_encoder_learns(data, tmp_path):
    """Same forward pass, so the in-context part gets the same gradients and takes the same step (no
    clipping here); the encoder learns from the queries only, so it moves differently."""
    def run(flag, out):
        cfg = _config(stage1=StageConfig(steps=3, batch_size=8, warmup_steps=1),
                      stage2=StageConfig(steps=1, batch_size=8, warmup_steps=0, num_examples=3,
                                         example_gradients=flag),
                      val_groups=0, grad_clip=1e9)
        result = train(cfg, data, out)
        return load_checkpoint(result.stage_checkpoints[2])[0].state_dict()

    full, detached = run(True, tmp_path / "full"), run(False, tmp_path / "detached")
    encoder_moved = []
    for name, x in full.items():
        if name.startswith(("embedding.", "encoder.")):
            encoder_moved.append(not torch.equal(x, detached[name]))
        else:
            assert torch.allclose(x, detached[name], atol=1e-6), name
    assert any(encoder_moved)


def test_relaxed_wta_stage_trains_the_losing_modes_too(data, tmp_path):
    """With wta_relax the stage's loss reaches every decoder head; plain WTA leaves heads that never
    win in a batch where they were. Out-of-range settings are refused."""
    def heads(relax, out):
        cfg = _config(stage1=StageConfig(steps=3, batch_size=8, warmup_steps=1),
                      stage2=StageConfig(steps=1, batch_size=8, warmup_steps=0, num_examples=3, wta_relax=relax),
                      val_groups=0, grad_clip=1e9, weight_decay=0.0)
        result = train(cfg, data, out)
        before = load_checkpoint(result.stage_checkpoints[1])[0].state_dict()["decoder.heads.weight"]
        after = load_checkpoint(result.stage_checkpoints[2])[0].state_dict()["decoder.heads.weight"]
        return (after != before).any(dim=1).view(-1, 2).any(dim=1)  # (K,) heads that moved

    assert heads(0.5, tmp_path / "relaxed").all()
    assert not heads(0.0, tmp_path / "plain").all()
    for bad in (-0.1, 1.0):
        with pytest.raises(UserError, match="wta_relax"):
            StageConfig(steps=1, wta_relax=bad)


def test_bad_train_config_file_names_the_field(tmp_path):
    path = tmp_path / "train.toml"
    path.write_text('seed = 3\nmodel = "tiny"\n[stage1]\nsteps = 10\nbatchsize = 4\n')
    with pytest.raises(UserError, match=r"train.toml \[stage1\].*batchsize"):
        load_train_config(path)
    path.write_text('seed = 3\nmodel = { preset = "tiny", d_model = 48 }\n[stage1]\nsteps = 10\n')
    cfg = load_train_config(path)
    assert cfg.model.d_model == 48 and cfg.stage1.steps == 10 and cfg.seed == 3
    with pytest.raises(UserError, match="WindowSet"):
        train(_config(), [object()], tmp_path / "x")


def test_query_rows_restrict_the_choice_and_nothing_else(data):
    ws = data[0]
    past, t0, group = ws.primary_past, ws.t0, np.zeros(len(ws), np.int64)
    every = select_training_examples(past, t0, group, 5, t_obs=9, t_total=21)
    q = np.arange(0, len(ws), 7)
    some = select_training_examples(past, t0, group, 5, t_obs=9, t_total=21, query_rows=q)
    np.testing.assert_array_equal(some[q], every[q])
    assert (np.delete(some, q, axis=0) == -1).all()


def test_pg_es_training_examples_rerank_the_stes_candidates_by_the_guides_prediction(data):
    from testbed.predict.selection import pg_es_scores
    from testbed.predict.trajicl.batch import collate_windows
    from testbed.predict.trajicl.model import TrajICL
    from testbed.predict.trajicl.train_data import Block, examples_for, gather_corpus, pg_es_training_examples

    mc = preset("tiny")
    torch.manual_seed(0)
    guide = TrajICL(mc)
    corpus = gather_corpus(data, mc.max_agents, mc.t_obs, mc.t_total)
    m, c = 3, 8
    block = Block(corpus, np.arange(len(corpus.traj)), examples_for(corpus, m, mc, "no_future_overlap"))
    stage = StageConfig(steps=1, num_examples=m, pg_es_fraction=1.0, pg_es_candidates=c)
    chosen = pg_es_training_examples(guide, block, stage, "no_future_overlap", seed=0)
    cand = examples_for(corpus, c, mc, "no_future_overlap")
    np.testing.assert_array_equal(cand[:, -m:], block.examples)  # STES top-M = the top of the top-C
    assert all(set(x[x >= 0]) <= set(k[k >= 0]) for x, k in zip(chosen, cand))  # eligible candidates only
    assert (chosen != block.examples).any()
    # brute force for some rows: the guide's prediction in the world frame, scored against every candidate
    primary = corpus.traj[:, 0]
    for r in np.linspace(0, len(primary) - 1, 12).astype(int):
        batch = collate_windows(corpus.traj, corpus.mask, np.array([r]), block.examples[[r]], t_obs=mc.t_obs,
                                max_agents=mc.max_agents, with_target=False)
        with torch.no_grad():
            pred = guide(batch).pred.numpy() + primary[r, mc.t_obs - 1]
        k = cand[r][cand[r] >= 0]
        s = pg_es_scores(primary[[r], :mc.t_obs], pred, primary[k][None, :, :mc.t_obs],
                         primary[k][None, :, mc.t_obs:])[0]
        expected = k[np.argsort(s, kind="stable")[-m:]]
        assert set(chosen[r][chosen[r] >= 0]) == set(expected), r
    # fraction 0.5: the rows left to STES keep their examples; C = M changes nothing but the order
    half = pg_es_training_examples(guide, block, StageConfig(steps=1, num_examples=m, pg_es_fraction=0.5,
                                                             pg_es_candidates=c), "no_future_overlap", seed=0)
    changed = (half != block.examples).any(axis=1)
    assert 0 < changed.mean() < 0.75
    same = pg_es_training_examples(guide, block, StageConfig(steps=1, num_examples=m, pg_es_fraction=1.0,
                                                             pg_es_candidates=m), "no_future_overlap", seed=0)
    assert all(set(a) == set(b) for a, b in zip(same, block.examples))


def test_pg_es_settings_are_checked():
    with pytest.raises(UserError, match="pg_es_fraction"):
        StageConfig(steps=1, pg_es_fraction=1.5)
    with pytest.raises(UserError, match="pg_es_candidates"):
        StageConfig(steps=1, num_examples=8, pg_es_fraction=0.5, pg_es_candidates=4)
    with pytest.raises(UserError, match="pg_es_reduce"):
        StageConfig(steps=1, pg_es_reduce="mean")


def test_queries_per_shard_needs_a_streamed_dataset(data, tmp_path):
    with pytest.raises(UserError, match="stream_queries_per_shard"):
        train(_config(stream_queries_per_shard=10), data, tmp_path)
