"""Where the training batches come from: windows gathered by scene group, the examples each query
gets (chosen within its group, never holding its answer), and the batch schedule, in memory or
streamed from a dataset a few shards at a time. Everything is a function of the seed, so a resumed
run reads the same batches at the same steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch

from testbed.data.windows import WindowSet
from testbed.errors import UserError
from testbed.predict.selection import pg_es_select, stes_scores, top_m
from testbed.predict.trajicl.batch import collate_windows
from testbed.predict.trajicl.config import TrajICLConfig
from testbed.predict.trajicl.train_config import EXAMPLE_RULES, StageConfig, TrainConfig

__all__ = ["Corpus", "Block", "gather_corpus", "select_training_examples", "examples_for", "pg_es_training_examples",
           "InMemory", "ShardStream",
           "TrainingData", "training_data"]


@dataclass
class Corpus:
    """All windows in one array, world frame, cut to the model's agents; ``group`` = scene group id."""

    traj: np.ndarray  # (W, N, T, 2) float32
    mask: np.ndarray  # (W, N, T) bool
    t0: np.ndarray  # (W,) int64
    group: np.ndarray  # (W,) int64
    group_names: list[str]
    t_obs: int

    def rows_of_groups(self, groups: np.ndarray) -> np.ndarray:
        return np.nonzero(np.isin(self.group, groups))[0]


def gather_corpus(data, n_agents: int, t_obs: int, t_total: int) -> Corpus:
    if callable(data):
        data = data()
    trajs, masks, t0s, groups, names = [], [], [], [], []
    for i, ws in enumerate(data):
        if not isinstance(ws, WindowSet):
            raise UserError(f"train: data item {i} is a {type(ws).__name__}, expected a WindowSet")
        if ws.t_obs != t_obs or ws.num_steps != t_total:
            raise UserError(f"train: data item {i} has t_obs={ws.t_obs}, T={ws.num_steps}; "
                            f"the model expects t_obs={t_obs}, T={t_total}")
        if len(ws) == 0:
            continue
        ws = ws.with_agents(n_agents)
        for s in np.unique(ws.scene):
            rows = ws.scene == s
            groups.append(np.full(int(rows.sum()), len(names), np.int64))
            names.append(f"{i}:{ws.scene_names[s]}")
            trajs.append(ws.traj[rows])
            masks.append(ws.mask[rows])
            t0s.append(ws.t0[rows])
    if not trajs:
        raise UserError("train: no windows in the training data")
    return Corpus(np.concatenate(trajs), np.concatenate(masks), np.concatenate(t0s), np.concatenate(groups),
                   names, t_obs)


def select_training_examples(primary_past: np.ndarray, t0: np.ndarray, group: np.ndarray, m: int, *,
                             t_obs: int, t_total: int, rule: str = "no_future_overlap",
                             chunk: int = 256, query_rows: np.ndarray | None = None) -> np.ndarray:
    """STES examples for every window among the eligible windows of its own scene group.

    primary_past: ``(W, T_OBS, 2)`` world [m]; t0: ``(W,)`` first step of each window; group: ``(W,)``.
    Scores are C2's ``stes_scores`` normalised over the whole group; ineligible windows (see the
    module docstring) are then excluded. Returns ``(W, m)`` int64 row indices ordered least..most
    similar, -1 (at the front) where fewer than m windows are eligible. query_rows: choose only for
    these rows (the other rows stay -1; every window of a group remains a candidate).
    """
    if rule not in EXAMPLE_RULES:
        raise UserError(f"select_training_examples: rule must be one of {EXAMPLE_RULES}, got {rule!r}")
    W = len(t0)
    t_pred = t_total - t_obs
    out = np.full((W, m), -1, np.int64)
    if m == 0:
        return out
    wanted = None if query_rows is None else np.isin(np.arange(W), query_rows)
    for g in np.unique(group):
        rows = np.nonzero(group == g)[0]
        pool_past, pool_t0 = primary_past[rows], t0[rows]
        queries = rows if wanted is None else rows[wanted[rows]]
        for s in range(0, len(queries), chunk):
            q = queries[s:s + chunk]
            scores = stes_scores(primary_past[q], pool_past)  # (q, P)
            dt = pool_t0[None, :] - t0[q][:, None]  # candidate start - query start
            if rule == "causal":
                eligible = dt <= -t_pred  # finished by the query's last observed step
            else:
                eligible = (dt <= -t_pred) | (dt >= t_total)  # no step inside the query's future
            scores = np.where(eligible, scores, -np.inf)
            local = top_m(scores, m)  # (q, <=m) ascending similarity
            ok = np.isfinite(np.take_along_axis(scores, local, axis=1))
            chosen = np.where(ok, rows[local], -1)
            out[q, m - chosen.shape[1]:] = chosen
    return out


def epoch_rows(n: int, batch: int, seed: int, stage: int, step: int, cache: dict) -> np.ndarray:
    """Rows of batch ``step``: consecutive slices of one seeded permutation per epoch."""
    start = step * batch
    idx = np.arange(start, start + batch)
    epochs, pos = idx // n, idx % n
    out = np.empty(batch, np.int64)
    for e in np.unique(epochs):
        if e not in cache:
            cache.clear()
            cache[e] = np.random.default_rng([seed, stage, int(e)]).permutation(n)
        out[epochs == e] = cache[e][pos[epochs == e]]
    return out


@dataclass
class Block:
    """Windows a stretch of training steps draws from: a corpus, its trainable rows, their examples."""

    corpus: Corpus
    rows: np.ndarray  # (R,) trainable rows of corpus
    examples: np.ndarray | None  # (W, M) example rows for every corpus row, or None in stage 1
    features: torch.Tensor | None = None  # frozen-encoder example features (W, T, D)


def examples_for(corpus: Corpus, m: int, mc: TrajICLConfig, rule: str,
                 query_rows: np.ndarray | None = None) -> np.ndarray | None:
    if not m:
        return None
    return select_training_examples(corpus.traj[:, 0, :mc.t_obs], corpus.t0, corpus.group, m,
                                    t_obs=mc.t_obs, t_total=mc.t_total, rule=rule, query_rows=query_rows)


def pg_es_training_examples(guide: torch.nn.Module, block: Block, stage: StageConfig, rule: str, seed: int,
                            chunk: int = 64) -> np.ndarray:
    """The block's examples with a seeded ``stage.pg_es_fraction`` of its rows re-chosen by PG-ES.

    For each picked row: the STES top-``pg_es_candidates`` of its group (eligible windows only), the
    guide's prediction from the STES top-M (no augmentation), then :func:`pg_es_select` over those
    candidates. Returns ``(W, M)`` like ``block.examples`` (the other rows unchanged).
    """
    corpus, out = block.corpus, block.examples.copy()
    m, t_obs = out.shape[1], corpus.t_obs
    t_total = corpus.traj.shape[2]
    rng = np.random.default_rng([seed, 13, len(corpus.traj), len(block.rows)])
    pick = np.unique(block.rows[rng.random(len(block.rows)) < stage.pg_es_fraction])
    if not len(pick) or not m:
        return out
    primary = corpus.traj[:, 0]  # (W, T, 2) world [m]
    cand = select_training_examples(primary[:, :t_obs], corpus.t0, corpus.group, stage.pg_es_candidates,
                                    t_obs=t_obs, t_total=t_total, rule=rule, query_rows=pick)[pick]  # (P, C)
    device = next(guide.parameters()).device
    was_training = guide.training
    guide.eval()
    with torch.inference_mode():
        for s in range(0, len(pick), chunk):
            r, c = pick[s:s + chunk], cand[s:s + chunk]
            batch = collate_windows(corpus.traj, corpus.mask, r, c[:, -m:], t_obs=t_obs,
                                    max_agents=guide.config.max_agents, with_target=False)
            pred = guide(batch.to(device)).pred.cpu().numpy()  # (B, K, T_PRED, 2) centred [m]
            pred = pred + primary[r, t_obs - 1][:, None, None]  # world [m]
            out[r] = pg_es_select(primary[r, :t_obs], pred, c, primary[:, :t_obs], primary[:, t_obs:], m,
                                  stage.pg_es_reduce)
    guide.train(was_training)
    return out


class InMemory:
    """All training windows in one block; batches are slices of one permutation per epoch."""

    def __init__(self, block: Block, batch: int, seed: int, stage: int) -> None:
        self.block, self.batch, self.seed, self.stage = block, batch, seed, stage
        self._perm: dict = {}

    def batch_rows(self, step: int) -> tuple[Block, np.ndarray]:
        local = epoch_rows(len(self.block.rows), self.batch, self.seed, self.stage, step, self._perm)
        return self.block, self.block.rows[local]


class ShardStream:
    """Training blocks of ``k`` dataset shards, so memory holds about k shards at a time.

    Each epoch visits the training shards in a seeded order, k at a time; a block serves
    ``ceil(windows / batch)`` steps (one pass over its windows, in a seeded permutation), then the
    next block is loaded. The schedule is a function of (seed, stage, the manifest's window counts),
    so a resumed run loads the same blocks at the same steps. Examples (stage 2) are chosen within
    each shard, as in memory.
    """

    def __init__(self, dataset, shards: np.ndarray, k: int, batch: int, seed: int, stage: StageConfig,
                 stage_id: int, mc: TrajICLConfig, rule: str, prepare: Callable[[Block], Block],
                 queries_per_shard: int = 0) -> None:
        self.dataset, self.shards, self.k, self.batch = dataset, np.asarray(shards), k, batch
        self.seed, self.stage, self.stage_id, self.mc, self.rule = seed, stage, stage_id, mc, rule
        self.prepare, self.queries_per_shard = prepare, queries_per_shard
        self.counts = np.array([dataset.shards[i].num_windows for i in range(len(dataset))])
        if queries_per_shard:
            self.counts = np.minimum(self.counts, queries_per_shard)  # queries a shard serves per epoch
        self.starts: list[int] = [0]  # first step of each scheduled block, plus the end of the last
        self.members: list[tuple[int, ...]] = []
        self.keys: list[tuple[int, int]] = []  # (epoch, block in epoch)
        self._loaded: tuple[int, Block, np.ndarray] | None = None

    def _extend(self) -> None:
        epoch = self.keys[-1][0] + 1 if self.keys else 0
        order = self.shards[np.random.default_rng([self.seed, self.stage_id, epoch, 7]).permutation(len(self.shards))]
        for b, start in enumerate(range(0, len(order), self.k)):
            members = tuple(int(i) for i in order[start:start + self.k])
            n = int(self.counts[list(members)].sum())
            self.members.append(members)
            self.keys.append((epoch, b))
            self.starts.append(self.starts[-1] + max(1, math.ceil(n / self.batch)))

    def batch_rows(self, step: int) -> tuple[Block, np.ndarray]:
        while self.starts[-1] <= step:
            self._extend()
        index = int(np.searchsorted(self.starts, step, side="right")) - 1
        if self._loaded is None or self._loaded[0] != index:
            windows = [self.dataset.read_shard(i) for i in self.members[index]]
            corpus = gather_corpus(windows, self.mc.max_agents, self.mc.t_obs, self.mc.t_total)
            rows = self._query_rows(windows, index)
            examples = examples_for(corpus, self.stage.num_examples, self.mc, self.rule,
                                    rows if self.queries_per_shard else None)
            block = self.prepare(Block(corpus, rows, examples))
            perm = np.random.default_rng([self.seed, self.stage_id, *self.keys[index], 8]).permutation(len(block.rows))
            self._loaded = (index, block, perm)
        _, block, perm = self._loaded
        offset = (step - self.starts[index]) * self.batch
        return block, block.rows[perm[np.arange(offset, offset + self.batch) % len(perm)]]

    def _query_rows(self, windows: list[WindowSet], index: int) -> np.ndarray:
        """Corpus rows that are queries in block ``index``: all, or a seeded draw per shard."""
        sizes = [len(w) for w in windows]  # gather_corpus keeps each shard's windows contiguous, in order
        if not self.queries_per_shard:
            return np.arange(sum(sizes))
        epoch, q = self.keys[index][0], self.queries_per_shard
        offsets = np.cumsum([0] + sizes)
        rows = []
        for j, (shard, n) in enumerate(zip(self.members[index], sizes)):
            local = np.arange(n) if n <= q else np.sort(
                np.random.default_rng([self.seed, self.stage_id, epoch, shard, 9]).choice(n, q, replace=False))
            rows.append(offsets[j] + local)
        return np.concatenate(rows)


@dataclass
class TrainingData:
    """Where a run's batches come from: in memory (one corpus) or streamed from a Dataset."""

    config: TrainConfig
    num_train: int
    num_val: int
    num_groups: int
    group_names: list
    stream: bool
    corpus: Corpus | None = None  # in memory
    train_rows: np.ndarray | None = None
    val_rows: np.ndarray | None = None
    dataset: Any = None  # streamed
    train_shards: np.ndarray | None = None
    val_corpus: Corpus | None = None
    _examples: dict = field(default_factory=dict)

    def _stage_examples(self, corpus: Corpus, m: int, query_rows: np.ndarray | None = None) -> np.ndarray | None:
        key = (id(corpus), m, query_rows is None)
        if key not in self._examples:
            self._examples[key] = examples_for(corpus, m, self.config.model, self.config.example_rule, query_rows)
        return self._examples[key]

    def factory(self, stage_id: int, stage: StageConfig) -> Callable:
        cfg = self.config
        if not self.stream:
            block = Block(self.corpus, self.train_rows, self._stage_examples(self.corpus, stage.num_examples))
            return lambda prepare: InMemory(prepare(block), stage.batch_size, cfg.seed, stage_id)
        return lambda prepare: ShardStream(self.dataset, self.train_shards, cfg.stream_shards, stage.batch_size,
                                            cfg.seed, stage, stage_id, cfg.model, cfg.example_rule, prepare,
                                            cfg.stream_queries_per_shard)

    def validation(self, stage: StageConfig) -> Block | None:
        corpus = self.val_corpus if self.stream else self.corpus
        if corpus is None or not len(self.val_rows):
            return None
        # streamed: the validation corpus serves only its capped rows as queries
        return Block(corpus, self.val_rows,
                     self._stage_examples(corpus, stage.num_examples, self.val_rows if self.stream else None))


def training_data(config: TrainConfig, data) -> TrainingData:
    from testbed.data.dataset import Dataset

    mc = config.model
    stream = isinstance(data, Dataset) and config.stream_shards > 0
    if config.stream_queries_per_shard and not stream:
        raise UserError("train: stream_queries_per_shard applies to streamed data only (a dataset with "
                        "stream_shards > 0)")
    if isinstance(data, Dataset) and not stream:
        data = data.iter_windows
    if not stream:
        corpus = gather_corpus(data, mc.max_agents, mc.t_obs, mc.t_total)
        n_groups = len(corpus.group_names)
        if config.val_groups >= n_groups:
            raise UserError(f"train: val_groups={config.val_groups} leaves no training scene (there are {n_groups})")
        val_group_ids = np.arange(n_groups - config.val_groups, n_groups)
        train_rows = np.nonzero(~np.isin(corpus.group, val_group_ids))[0]
        val_rows = cap_validation(corpus.rows_of_groups(val_group_ids), config)
        return TrainingData(config, len(train_rows), len(val_rows), n_groups, corpus.group_names, False,
                             corpus=corpus, train_rows=train_rows, val_rows=val_rows)
    n_groups = len(data)
    if config.val_groups >= n_groups:
        raise UserError(f"train: val_groups={config.val_groups} leaves no training shard (the dataset has {n_groups})")
    n_train = n_groups - config.val_groups
    val_corpus, val_rows = None, np.zeros(0, np.int64)
    if config.val_groups:
        val_corpus = gather_corpus(list(data.iter_windows(range(n_train, n_groups))), mc.max_agents, mc.t_obs,
                                    mc.t_total)
        val_rows = cap_validation(np.arange(len(val_corpus.traj)), config)
    names = [s.name for s in data.shards]
    return TrainingData(config, sum(s.num_windows for s in data.shards[:n_train]), len(val_rows), n_groups, names,
                         True, dataset=data, train_shards=np.arange(n_train), val_rows=val_rows, val_corpus=val_corpus)


def cap_validation(rows: np.ndarray, config: TrainConfig) -> np.ndarray:
    if len(rows) > config.val_queries:
        rows = np.sort(np.random.default_rng([config.seed, 99]).choice(rows, config.val_queries, replace=False))
    return rows
