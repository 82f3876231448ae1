"""Examples as TrajICL defines them: the agents' pasts plus the primary's future only, and (offline)
never a frame later than the query's present."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from testbed.data.tracks import Tracks
from testbed.data.windows import extract_windows, split_by_first_appearance
from testbed.experiments.eval_prediction import evaluate_tracks
from testbed.predict import make_predictor
from testbed.predict.examples import mask_neighbour_futures
from testbed.predict.pool import ExamplePool
from testbed.predict.trajicl import TrajICL, collate_windows, preset
from testbed.predict.trajicl.batch import AugmentConfig
from testbed.predict.trajicl.model import TrajectoryEmbedding
from testbed.predict.trajicl.predictor import TrajICLPredictor
from testbed.predict.trajicl.train import StageConfig, TrainConfig, train
from trajicl_synthetic import synthetic_tracks, synthetic_windows

T_OBS = 9


@pytest.fixture
def recorded(monkeypatch):
    """Every (traj, mask) that reaches the model's example embedding."""
    seen = []
    original = TrajectoryEmbedding.embed_full

    def spy(self, traj, mask):
        seen.append((traj.detach().clone(), mask.clone()))
        return original(self, traj, mask)

    monkeypatch.setattr(TrajectoryEmbedding, "embed_full", spy)
    return seen


def _assert_no_neighbour_future(seen):
    assert seen, "no example reached the model"
    for traj, mask in seen:
        assert not mask[:, 1:, T_OBS:].any()
        assert mask[:, 0, T_OBS:].any()  # the primary keeps its future
        # what the embedding reads of a masked step is 0 (embed_full zeroes masked positions)
        assert torch.where(mask[..., None], traj, 0.0)[:, 1:, T_OBS:].abs().max() == 0


def test_data_paths_mask_neighbour_futures():
    ws = synthetic_windows(seed=3, n_scenes=1)[0]
    assert ws.mask[:, 1:, T_OBS:].any()  # the data do hold neighbours' futures
    rows = np.arange(len(ws))
    ex = np.stack([np.roll(rows, 1), np.roll(rows, 2)], 1)
    for augment in (None, AugmentConfig()):
        b = collate_windows(ws.traj, ws.mask, rows, ex, augment=augment, rng=np.random.default_rng(0))
        assert not b.ex_mask[:, :, 1:, T_OBS:].any() and b.ex_traj[:, :, 1:, T_OBS:].abs().max() == 0
        assert b.ex_mask[:, :, 0, T_OBS:].any()
    pool = ExamplePool(n_agents=6)
    pool.add(ws)
    g = pool.gather(np.arange(len(pool)))
    assert not g.ex_mask[:, 1:, T_OBS:].any() and np.abs(g.ex_traj[:, 1:, T_OBS:]).max() == 0
    m = np.ones((2, 3, 21), bool)
    out = mask_neighbour_futures(m)
    assert out[:, 0].all() and out[:, 1:, :T_OBS].all() and m.all()  # a copy; pasts kept


def test_training_gives_no_neighbour_future(recorded, tmp_path):
    data = synthetic_windows(seed=5, n_scenes=2)
    for freeze in (False, True):
        cfg = TrainConfig(model=preset("tiny"), stage1=StageConfig(steps=2, batch_size=8, warmup_steps=1),
                          stage2=StageConfig(steps=2, batch_size=4, warmup_steps=1, num_examples=3,
                                             freeze_encoder=freeze),
                          val_groups=1, val_queries=8, progress=False)
        result = train(cfg, data, tmp_path / str(freeze))
    _assert_no_neighbour_future(recorded)
    from testbed.predict.trajicl import load_checkpoint
    _, meta = load_checkpoint(result.checkpoint)
    assert meta["example_neighbour_futures"] == "masked"


def test_online_pool_gives_no_neighbour_future(recorded):
    torch.manual_seed(0)
    ws = synthetic_windows(seed=7, n_scenes=1)[0]
    for selection in ("stes", "pg_es", "random"):
        p = TrajICLPredictor(model=TrajICL(preset("tiny")), selection=selection, num_examples=4, pg_candidates=8)
        p.observe(ws.subset(np.arange(len(ws) // 2)))
        q = ws.subset(np.arange(len(ws) // 2, len(ws)))
        p.predict(q.traj[:5, 0, :T_OBS], q.mask[:5, 0, :T_OBS])
    _assert_no_neighbour_future(recorded)


class _Spy:
    """Wraps a predictor; at every predict call records the latest end step among observed windows."""

    def __init__(self, inner):
        self.inner, self.k, self.latest, self.calls = inner, inner.k, -1, []

    def reset(self):
        self.inner.reset()
        self.latest, self.calls = -1, []

    def observe(self, windows):
        self.latest = max(self.latest, int(windows.end_step.max()))
        self.inner.observe(windows)

    def predict(self, past, mask):
        self.calls.append(self.latest)
        return self.inner.predict(past, mask)


def test_offline_evaluation_is_causal_and_masked(recorded):
    tracks = synthetic_tracks(21, turn_rate=0.1, steps=90, n_peds=40)
    pool, queries = split_by_first_appearance(extract_windows(tracks), 0.8)
    assert pool.end_step.max() > queries.t0.min() + T_OBS - 1  # a non-causal pool was possible
    spies = {"stes": _Spy(TrajICLPredictor(model=TrajICL(preset("tiny")), selection="stes", num_examples=4)),
             "knn": _Spy(make_predictor("knn_stes"))}
    res = evaluate_tracks(tracks, spies)
    present = np.unique(queries.t0) + T_OBS - 1
    for spy in spies.values():
        assert len(spy.calls) == len(present)
        assert (np.array(spy.calls) <= present).all()
        assert max(spy.calls) > 0  # examples were used at all
    assert res[0].n_queries == len(queries)
    _assert_no_neighbour_future(recorded)
