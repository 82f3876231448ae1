"""Training streamed from a generated dataset: bounded blocks, full coverage, bit-for-bit resume."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from testbed.data.dataset import Dataset
from testbed.pipeline.generate import GenerateConfig, generate_dataset
from testbed.predict.trajicl import load_checkpoint, preset
from testbed.predict.trajicl.train import StageConfig, TrainConfig, train
from testbed.predict.trajicl.train_data import ShardStream


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Dataset:
    out = tmp_path_factory.mktemp("stream") / "data"
    generate_dataset(GenerateConfig(scenes=5, duration_s=20.0, warmup_s=4.0, exports=()), out, backend="serial",
                     progress=False)
    return Dataset(out)


def _config(**overrides) -> TrainConfig:
    base = dict(model=preset("tiny"), stage1=StageConfig(steps=12, batch_size=16, warmup_steps=3),
                stage2=StageConfig(steps=8, batch_size=8, warmup_steps=3, num_examples=3),
                checkpoint_every=5, log_every=5, val_groups=1, val_queries=32, seed=3, progress=False,
                stream_shards=2)
    base.update(overrides)
    return TrainConfig(**base)


def test_stream_blocks_hold_at_most_k_shards_and_cover_each_epoch(dataset):
    cfg = _config()
    train_shards = np.arange(len(dataset) - 1)  # the last one validates
    stream = ShardStream(dataset, train_shards, 2, 16, cfg.seed, cfg.stage2, 2, cfg.model, cfg.example_rule,
                          prepare=lambda b: b)
    seen: dict[int, list] = {}
    step = 0
    while len(stream.keys) < 2 * 2 or stream.keys[-1][0] < 1:  # two epochs scheduled
        block, rows = stream.batch_rows(step)
        assert len(rows) == 16 and len(block.corpus.group_names) <= 2
        ex = block.examples[rows]
        # examples come from the query's own shard
        assert all(block.corpus.group[e] == block.corpus.group[r] for r, es in zip(rows, ex) for e in es if e >= 0)
        step += 1
    for (epoch, _), members in zip(stream.keys, stream.members):
        seen.setdefault(epoch, []).extend(members)
    for epoch, members in seen.items():
        if epoch < stream.keys[-1][0]:  # finished epochs
            assert sorted(members) == list(train_shards)
    # a block serves about one pass over its windows
    for i, members in enumerate(stream.members):
        n = sum(dataset.shards[m].num_windows for m in members)
        assert stream.starts[i + 1] - stream.starts[i] == max(1, -(-n // 16))


def _assert_resume_is_bit_for_bit(cfg: TrainConfig, dataset, tmp_path) -> tuple:
    """Train ``cfg`` in one go and stopped in stage 2 then resumed: the same weights. Returns the
    uninterrupted run's result and checkpoint meta."""
    full = train(cfg, dataset, tmp_path / "full")
    part = train(cfg, dataset, tmp_path / "part", stop_after=15)  # stops in stage 2
    assert not part.complete
    resumed = train(cfg, dataset, tmp_path / "part")
    a, meta = load_checkpoint(full.checkpoint)
    b, _ = load_checkpoint(resumed.checkpoint)
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), name
    return full, meta


def test_streamed_training_resumes_bit_for_bit(dataset, tmp_path):
    full, meta = _assert_resume_is_bit_for_bit(_config(), dataset, tmp_path)
    assert full.complete and full.val[2]["minfde"] > 0
    assert meta["train_config"]["stream_shards"] == 2


def test_stream_and_memory_see_the_same_training_windows(dataset, tmp_path):
    streamed = train(_config(stage2=StageConfig(steps=1, batch_size=4, num_examples=2)), dataset, tmp_path / "s")
    loaded = train(_config(stream_shards=0, stage2=StageConfig(steps=1, batch_size=4, num_examples=2)), dataset,
                   tmp_path / "m")
    _, ms = load_checkpoint(streamed.checkpoint)
    _, mm = load_checkpoint(loaded.checkpoint)
    assert ms["num_train_windows"] == mm["num_train_windows"] == sum(s.num_windows for s in dataset.shards[:-1])
    # validation uses the same held-out shard either way
    assert streamed.val[1]["minade"] > 0 and loaded.val[1]["minade"] > 0


def test_queries_per_shard_draws_a_bounded_seeded_subset_and_keeps_every_window_a_candidate(dataset):
    cfg = _config()
    train_shards = np.arange(len(dataset) - 1)
    q = 40

    def stream():
        return ShardStream(dataset, train_shards, 2, 16, cfg.seed, cfg.stage2, 2, cfg.model, cfg.example_rule,
                           prepare=lambda b: b, queries_per_shard=q)

    a, b = stream(), stream()
    block, _ = a.batch_rows(0)
    block_b, _ = b.batch_rows(0)
    np.testing.assert_array_equal(block.rows, block_b.rows)  # seeded
    sizes = [dataset.shards[m].num_windows for m in a.members[0]]
    assert len(block.rows) == sum(min(q, n) for n in sizes) < sum(sizes)
    assert a.starts[1] - a.starts[0] == max(1, -(-len(block.rows) // 16))
    ex = block.examples
    others = np.setdiff1d(np.arange(len(block.corpus.traj)), block.rows)
    assert (ex[others] == -1).all() and (ex[block.rows] >= 0).any()
    # examples of the drawn queries may be windows that are not queries themselves
    assert np.isin(ex[block.rows][ex[block.rows] >= 0], others).any()
    # another epoch draws other queries from the same shards
    windows = [dataset.read_shard(m) for m in a.members[0]]
    a.keys.append((a.keys[0][0] + 1, 0))
    a.members.append(a.members[0])
    assert not np.array_equal(a._query_rows(windows, len(a.keys) - 1), block.rows)


def test_pg_es_examples_training_resumes_bit_for_bit(dataset, tmp_path):
    stage2 = StageConfig(steps=8, batch_size=8, warmup_steps=3, num_examples=3, pg_es_fraction=0.5,
                         pg_es_candidates=6)
    _, meta = _assert_resume_is_bit_for_bit(_config(stage2=stage2, stream_queries_per_shard=60), dataset, tmp_path)
    assert meta["train_config"]["stage2"]["pg_es_fraction"] == 0.5
