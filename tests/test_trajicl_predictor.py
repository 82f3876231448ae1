"""TrajICLPredictor: protocol, selection modes, pool feature cache, agreement with the network."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from testbed.errors import UserError
from testbed.predict import make_predictor
from testbed.predict.protocol import Predictor
from testbed.predict.trajicl import collate_windows, preset, save_checkpoint
from testbed.predict.trajicl.predictor import TrajICLPredictor


def _now(windows, rows):
    """Observed pasts of a few windows' primaries as predict() input (no neighbours)."""
    return windows.traj[rows, 0, :9].astype(np.float64), np.ones((len(rows), 9), bool)


def test_protocol_shapes_and_unobserved_pedestrians(model, windows):
    pred = TrajICLPredictor(model=model, selection="stes")
    assert isinstance(pred, Predictor) and pred.k == 20
    past, mask = _now(windows, np.arange(4))
    mask[2] = False
    out = pred.predict(past, mask)  # empty pool: zero-shot
    assert out.shape == (4, 20, 12, 2) and np.isfinite(out).all()
    assert (out[2] == 0).all() and not (out[0] == 0).all()


@pytest.mark.parametrize("selection", ["stes", "pg_es", "random", "none"])
def test_every_selection_runs_on_a_filled_pool(model, windows, selection):
    pred = TrajICLPredictor(model=model, selection=selection, num_examples=4, pg_candidates=8, pg_iterations=2)
    pred.observe(windows.subset(np.arange(60)))
    past, mask = _now(windows, np.arange(60, 70))
    out = pred.predict(past, mask)
    assert out.shape == (10, 20, 12, 2) and np.isfinite(out).all()
    pred.reset()
    assert len(pred.pool) == 0


def test_stes_prediction_equals_the_network_on_collated_examples(model, windows):
    """Cached pool features + world/centred conversions give exactly what the network gives."""
    pool_rows, q_rows = np.arange(50), np.arange(80, 84)
    pred = TrajICLPredictor(model=model, selection="stes", num_examples=4, radius=0.0)  # no neighbours
    pred.observe(windows.subset(pool_rows))
    queries = windows.with_agents(preset("tiny").max_agents)
    past = queries.traj[q_rows, 0, :9].astype(np.float64)
    out = pred.predict(past, np.ones((4, 9), bool))
    chosen = pred.pool.stes_index().select(past, 4)  # pool index == window row (no eviction)
    solo = queries.subset(q_rows)
    solo.mask[:, 1:] = False  # predict() saw only the primaries
    traj = np.concatenate([queries.traj[pool_rows], solo.traj])
    mask = np.concatenate([queries.mask[pool_rows], solo.mask])
    batch = collate_windows(traj, mask, 50 + np.arange(4), chosen, with_target=False)
    with torch.no_grad():
        ref = model(batch).pred.numpy() + past[:, -1][:, None, None]
    np.testing.assert_allclose(out, ref, atol=1e-4)


def test_pool_features_are_computed_once(model, windows, monkeypatch):
    pred = TrajICLPredictor(model=model, selection="pg_es", num_examples=4, pg_candidates=8)
    pred.observe(windows.subset(np.arange(60)))
    calls = []
    original = model.encode_examples
    monkeypatch.setattr(model, "encode_examples", lambda t, m: calls.append(len(t)) or original(t, m))
    past, mask = _now(windows, np.arange(60, 66))
    first = pred.predict(past, mask)
    n_first = sum(calls)
    again = pred.predict(past, mask)
    assert n_first > 0 and sum(calls) == n_first
    np.testing.assert_array_equal(first, again)


def test_pg_es_readings_differ_and_iterations_validated(model, windows):
    outs = {}
    for reduce in ("min_similarity", "max_similarity"):
        p = TrajICLPredictor(model=model, selection="pg_es", pg_reduce=reduce, num_examples=4, pg_candidates=16)
        p.observe(windows.subset(np.arange(60)))
        outs[reduce] = p.predict(*_now(windows, np.arange(60, 70)))
    assert not np.allclose(outs["min_similarity"], outs["max_similarity"])
    with pytest.raises(UserError, match="pg_iterations"):
        TrajICLPredictor(model=model, pg_iterations=4)


def test_registry_loads_a_checkpoint(model, windows, tmp_path):
    path = tmp_path / "m.safetensors"
    save_checkpoint(path, model, {"stage": 2})
    pred = make_predictor("trajicl", checkpoint=path, selection="stes")
    past, mask = _now(windows, np.arange(3))
    np.testing.assert_allclose(pred.predict(past, mask),
                               TrajICLPredictor(model=model, selection="stes").predict(past, mask), atol=1e-6)
    with pytest.raises(UserError, match="not found"):
        make_predictor("trajicl", checkpoint=tmp_path / "missing.safetensors")


@pytest.mark.parametrize("selection", ["stes", "pg_es", "none"])
def test_a_batch_split_over_threads_predicts_what_one_thread_does(model, windows, selection):
    """threads=3 cuts 40 queries into 3 parts on worker threads (each filling the shared feature
    cache); predictions equal the one-part call to float rounding, and the examples exactly."""
    from testbed.predict.trajicl import predictor as predictor_module

    assert [(p.start, p.stop) for p in predictor_module.batch_parts(40, 3)] == [(0, 13), (13, 27), (27, 40)]
    assert len(predictor_module.batch_parts(15, 3)) == 1  # parts of fewer than MIN_QUERIES_PER_THREAD: no split
    past, mask = _now(windows, np.arange(60, 100))
    threads_before = torch.get_num_threads()
    results = []
    for threads in (1, 3, 3):
        pred = TrajICLPredictor(model=model, selection=selection, num_examples=4, pg_candidates=8, threads=threads)
        assert len(pred.batch_split(40)) == 1  # empty pool: zero-shot, one part
        pred.observe(windows.subset(np.arange(60)))
        assert len(pred.batch_split(40)) == (1 if selection == "none" else threads)  # zero-shot stays one part
        results.append((pred.predict(past, mask), pred.last_examples))
    (one, ex_one), (split, ex_split), (again, _) = results
    np.testing.assert_allclose(split, one, atol=1e-5)
    np.testing.assert_array_equal(ex_split[0], ex_one[0])
    np.testing.assert_array_equal(ex_split[1], ex_one[1])
    assert np.array_equal(split, again)  # same inputs and thread count: same bytes
    assert torch.get_num_threads() == threads_before  # the workers' one thread is their own


def test_threads_is_validated(model):
    with pytest.raises(UserError, match="threads"):
        TrajICLPredictor(model=model, threads=0)
