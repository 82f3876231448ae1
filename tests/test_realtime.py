"""The fast closed loop: predicting a subset (targets), the reach test, the wrapper's fast path, the
FLOP meter against an independent count, int8, the weight-keyed feature cache, bench options."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from env_scenes import GALLERY, write_scene
from testbed.env import CrowdNavEnv, PredictionWrapper
from testbed.env.relevance import RelevanceConfig, constant_velocity_modes, relevant_people
from testbed.errors import UserError
from testbed.predict.pool import ExamplePool
from testbed.predict.trajicl import TrajICL, preset
from testbed.predict.trajicl.flops import NetworkMeter, matmul_limit_ms
from testbed.predict.trajicl.predictor import TrajICLPredictor, weights_fingerprint


def _crowd(n=9, seed=0):
    """Pasts of ``n`` people walking in a 6 x 6 m square (everyone a neighbour of someone)."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(0, 6, (n, 2))
    vel = rng.normal(0, 0.5, (n, 2))
    past = start[:, None] + vel[:, None] * np.arange(9)[None, :, None]
    return past, np.ones((n, 9), bool)


@pytest.mark.parametrize("selection", ["none", "stes", "pg_es"])
def test_targets_rows_equal_the_full_call(model, windows, selection):
    pool = ExamplePool(capacity=500, n_agents=model.config.max_agents)
    pool.add(windows)
    pred = TrajICLPredictor(model=model, selection=selection, pool=pool)
    past, mask = _crowd()
    full = pred.predict(past, mask)
    some = np.array([1, 4, 7])
    part = pred.predict(past, mask, targets=some)
    np.testing.assert_allclose(part[some], full[some], atol=1e-5)  # neighbours still seen
    others = np.setdiff1d(np.arange(len(past)), some)
    assert (part[others] == 0).all()
    as_mask = np.zeros(len(past), bool)
    as_mask[some] = True
    np.testing.assert_array_equal(pred.predict(past, mask, targets=as_mask), part)
    assert (pred.predict(past, mask, targets=np.zeros(0, np.int64)) == 0).all()
    with pytest.raises(ValueError):
        pred.predict(past, mask, targets=np.array([len(past)]))


def test_feature_cache_key_follows_the_weights(model):
    same = TrajICL(model.config).eval()
    same.load_state_dict(model.state_dict())
    assert weights_fingerprint(same) == weights_fingerprint(model)
    with torch.no_grad():
        same.decoder.heads.bias.add_(1e-3)
    assert weights_fingerprint(same) != weights_fingerprint(model)
    a = TrajICLPredictor(model=model, selection="stes")
    b = TrajICLPredictor(model=same, selection="stes", pool=a.pool)
    assert a._feature_key != b._feature_key
    assert TrajICLPredictor(model=model, quantize="int8")._feature_key != a._feature_key
    assert TrajICLPredictor(model=model, quantize="bf16")._feature_key != a._feature_key


def _float32_and(model, windows, selection: str, quantize: str):
    """Predictions of the same crowd in float32 and with ``quantize``, on one shared pool, and the
    reduced-precision predictor."""
    pool = ExamplePool(capacity=500, n_agents=model.config.max_agents)
    pool.add(windows)
    past, mask = _crowd()
    f32 = TrajICLPredictor(model=model, selection=selection, pool=pool).predict(past, mask)
    other = TrajICLPredictor(model=model, selection=selection, pool=pool, quantize=quantize)
    return f32, other.predict(past, mask), other


def test_int8_predicts_close_to_float32(model, windows):
    f32, i8, _ = _float32_and(model, windows, "stes", "int8")
    assert i8.shape == f32.shape and np.isfinite(i8).all()
    assert np.abs(i8 - f32).max() < 0.5  # same model, rounded weights: metres apart would be a bug
    assert isinstance(model.decoder.heads, torch.nn.Linear)  # the caller's model is left as it was
    with pytest.raises(UserError):
        TrajICLPredictor(model=model, quantize="int4")


def test_bf16_predicts_close_to_float32_and_caches_float32_features(model, windows):
    f32, b16, half = _float32_and(model, windows, "pg_es", "bf16")
    assert b16.dtype == np.float64 and b16.shape == f32.shape and np.isfinite(b16).all()
    assert 0 < np.abs(b16 - f32).max() < 0.5  # rounded arithmetic, same model
    assert half._pool_features(np.arange(3)).dtype == np.float32
    assert next(model.parameters()).dtype == torch.float32  # the weights stay float32


def test_flop_meter_matches_torch_count_of_the_linear_layers(model, windows):
    """The meter's linear products equal torch's own count (FlopCounterMode, from the aten calls);
    attention adds 2 x 2 B H n_out L (D/H) per layer on top, which torch counts where it runs as
    plain products (over at most _SHORT_KEYS keys) and, depending on its version, in SDPA."""
    from testbed.predict.trajicl.model import _SHORT_KEYS

    pool = ExamplePool(capacity=500, n_agents=model.config.max_agents)
    pool.add(windows)
    pred = TrajICLPredictor(model=model, selection="pg_es", pool=pool)
    past, mask = _crowd()
    pred.predict(past, mask)  # fill the feature cache
    meter = NetworkMeter(pred.model)
    with meter.active(), FlopCounterMode(display=False) as counter:
        pred.predict(past, mask)
    linear = sum(2 * k[1] * k[2] * k[3] * c for k, c in meter.shapes.items() if k[0] == "linear")
    attention = sum(2 * k[1] * k[2] * k[3] * k[4] * c for k, c in meter.shapes.items() if k[0] == "bmm")
    assert meter.flops == linear + attention and attention > 0
    dh = model.config.d_model // model.config.n_heads
    keys = lambda k: k[4] if k[3] == dh else k[3]  # noqa: E731  ("bmm", B H, n_out, D/H, L) or (..., L, D/H)
    plain = sum(2 * k[1] * k[2] * k[3] * k[4] * c for k, c in meter.shapes.items() if k[0] == "bmm" and keys(k) <= _SHORT_KEYS)
    assert 0 < plain < attention
    assert counter.get_total_flops() in (linear + plain, linear + attention)
    assert 0 < meter.network_s
    assert not hasattr(pred.model, "__dict__") or "encode_query" not in pred.model.__dict__  # unpatched
    assert matmul_limit_ms(meter.shapes, 1, repeats=1) > 0


def test_flop_meter_counts_a_split_batch_once(model, windows):
    """A batch split over threads does the same products in parts: the same FLOPs as one part, and
    the time inside the network counts overlapping parts once (never more than the call's wall time)."""
    import time

    pool = ExamplePool(capacity=500, n_agents=model.config.max_agents)
    pool.add(windows)
    past, mask = _crowd(n=24)
    flops, inside, wall = {}, {}, {}
    for threads in (1, 3):
        pred = TrajICLPredictor(model=model, selection="pg_es", pool=pool, threads=threads)
        pred.predict(past, mask)
        meter = NetworkMeter(pred.model)
        with meter.active():
            t0 = time.perf_counter()
            pred.predict(past, mask)
            wall[threads] = time.perf_counter() - t0
        flops[threads], inside[threads] = meter.flops, meter.network_s
    assert flops[3] == flops[1] > 0
    assert 0 < inside[3] <= wall[3]


def test_reach_test():
    cfg = RelevanceConfig(deviation=1.0, margin=1.5)
    robot = np.array([0.0, 0.0])
    t = np.arange(9)[None, :, None] * 0.4
    towards = np.array([15.0, 0.0]) + np.array([-1.3, 0.0]) * t[0]  # walking at the robot
    away = np.array([15.0, 0.0]) + np.array([1.3, 0.0]) * t[0]
    still_near = np.array([[1.0, 0.0]] * 9)
    far_still = np.array([[12.0, 0.0]] * 9)
    past = np.stack([towards, away, still_near, far_still, still_near])
    mask = np.ones((5, 9), bool)
    mask[4] = False  # never observed
    rel = relevant_people(past, mask, robot, 1.0, cfg)
    np.testing.assert_array_equal(rel, [True, False, True, False, False])
    # the documented radius: (v_robot + deviation) * 4.8 s + margin = 11.1 m for a standing person
    edge = np.array([[[11.0, 0.0]] * 9, [[11.2, 0.0]] * 9])
    np.testing.assert_array_equal(relevant_people(edge, np.ones((2, 9), bool), robot, 1.0, cfg), [True, False])
    cv = constant_velocity_modes(past[:1], mask[:1], k=3)
    assert cv.shape == (1, 3, 12, 2)
    np.testing.assert_allclose(cv[0, 0, -1], towards[-1] + np.array([-1.3 * 0.4 * 12, 0.0]), atol=1e-9)
    with pytest.raises(ValueError):
        RelevanceConfig(horizon=0)


def test_wrapper_fast_path(tmp_path, model):
    scene = write_scene(tmp_path, GALLERY)
    base = TrajICLPredictor(model=model, selection="none")
    tight = RelevanceConfig(deviation=0.0, margin=2.0, horizon=2)  # few people pass
    env = PredictionWrapper(CrowdNavEnv(scene=scene, n_max=16), base, fast=True, relevance=tight)
    ref = PredictionWrapper(CrowdNavEnv(scene=scene, n_max=16), base, fast=False, relevance=tight)
    obs, info = env.reset(seed=3)
    obs_ref, info_ref = ref.reset(seed=3)
    for _ in range(3):
        a = np.zeros(2)
        nxt = env.step(a)
        nxt_ref = ref.step(a)
        if nxt[2] or nxt[3]:  # ended (e.g. someone walked into the standing robot): keep the last one
            break
        (obs, _, _, _, info), (obs_ref, _, _, _, info_ref) = nxt, nxt_ref
    present = np.asarray(obs["ped_mask"]).max(axis=1) > 0
    rel = info["pred_relevant"]
    assert info["pred_model_count"] + info["pred_cvm_count"] == present.sum()
    assert info["pred_cvm_count"] == (present & ~rel).sum() > 0
    assert info_ref["pred_cvm_count"] == 0 and info_ref["pred_model_count"] == present.sum()
    np.testing.assert_array_equal(rel, info_ref["pred_relevant"])
    fast, full = obs["ped_future_pred"], obs_ref["ped_future_pred"]
    np.testing.assert_allclose(fast[rel], full[rel], atol=1e-4)  # TrajICL rows: as in the full path
    cvm = present & ~rel
    expect = constant_velocity_modes(obs["ped_past"][cvm], obs["ped_mask"][cvm] > 0.5, base.k)
    np.testing.assert_allclose(fast[cvm], expect, atol=1e-4)
    assert len(env.error_relevant) == len(env.error_history)


def test_bench_predict_fields_and_medium_shape(tmp_path):
    from testbed.experiments.bench_predict import model_config, run_bench_predict

    medium = model_config("medium")
    assert (medium.d_model, medium.n_heads, medium.d_ffn, medium.max_agents) == (96, 4, 384, 16)
    assert (medium.n_temporal_layers, medium.n_social_layers, medium.n_icl_layers) == (3, 2, 4)
    rec = run_bench_predict(pool_sizes=(300,), n_peds=4, repeats=1, preset_name="tiny", threads=1, progress=False,
                            json_path=tmp_path / "b.json")
    row = rec["results"][0]
    for key in ("pool_size", "zero-shot_ms", "stes_ms", "pg_es_ms", "retrieval_ms", "retrieval_exact",
                "zero-shot_min_ms", "index_build_ms", "pool_bytes_with_cache"):  # the old keys stay
        assert key in row
    for m in ("zero-shot", "stes", "pg_es"):
        assert row[f"{m}_gflop"] > 0 and 0 <= row[f"{m}_outside_share"] <= 1
        assert row[f"{m}_limit_1t_ms"] > 0 and row[f"{m}_gflops"] > 0
    assert row["pg_es_gflop"] > row["stes_gflop"] > row["zero-shot_gflop"]  # two passes > one > none
    for kind in ("int8", "bf16"):
        q = rec[kind]
        assert set(q["methods"]) == {"zero-shot", "stes", "pg_es"} and isinstance(q["keep"], bool)
        assert all(r[f"{kind}_ms"] > 0 and r["scored"] > 0 for r in q["methods"].values())
    assert "bfloat16 autocast" in rec["markdown"]
    assert (tmp_path / "b.json").exists() and len(rec["models"]) == 1
    split = run_bench_predict(pool_sizes=(300,), n_peds=16, repeats=1, preset_name="tiny", threads=2,
                              progress=False, int8=False, bf16=False)["results"][0]
    for m in ("zero-shot", "stes", "pg_es"):  # beside it: the same call as one part on 2 intra-op threads
        assert split[f"{m}_one_part_ms"] > 0 and split[f"{m}_parts"] == (1 if m == "zero-shot" else 2)
        assert split[f"{m}_of_limit"] == pytest.approx(split[f"{m}_limit_2t_ms"] / split[f"{m}_ms"])
    with pytest.raises(UserError, match="nope.toml"):
        model_config(config_path=tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("d_model = 96\nwidth = 3\n")
    with pytest.raises(UserError, match="width"):
        model_config(config_path=bad)


def test_bench_sim_jupedsim_row():
    from testbed.experiments.bench_sim import bench_jupedsim, bench_scene, format_markdown

    res = bench_jupedsim(bench_scene(20), 1, 1, 0, 0)
    try:
        import jupedsim  # noqa: F401
    except ImportError:
        assert res.ms_per_step is None and "not installed" in res.note
    else:
        assert res.ms_per_step > 0 and res.mean_population == 20
    assert "JuPedSim" in format_markdown([res])


def test_encode_pool_and_memo_across_resets(model, windows):
    pred = TrajICLPredictor(model=model, selection="stes", pool_capacity=500)
    pred.observe(windows)
    calls = []
    encode = pred.model.encode_examples

    def counting(traj, mask):
        calls.append(len(traj))
        return encode(traj, mask)

    pred.model.encode_examples = counting
    try:
        assert pred.encode_pool() == len(windows) and sum(calls) == len(windows)
        assert pred.encode_pool() == 0  # all cached now
        past, mask = _crowd()
        first = pred.predict(past, mask)
        assert sum(calls) == len(windows)  # predict found every example cached
        pred.reset()
        pred.observe(windows)  # the same windows again: the memo has them
        assert pred.encode_pool() == len(windows) and sum(calls) == len(windows)
        np.testing.assert_array_equal(pred.predict(past, mask), first)
        cold = TrajICLPredictor(model=model, selection="stes", pool_capacity=500, memo_size=0)
        cold.observe(windows)
        np.testing.assert_allclose(cold.predict(past, mask), first, atol=1e-5)  # lazily encoded: same result
    finally:
        del pred.model.encode_examples


def test_closed_loop_benchmark_fast_and_full_agree_on_relevant_people():
    from testbed.experiments.closed_loop_bench import closed_loop_benchmark, closed_loop_pair

    kw = dict(n_peds=10, pool_warmup_s=10.0, density=0.5, warmup_steps=0)
    pair = closed_loop_pair(14, **kw)
    fast, full = pair["fast"], pair["full"]
    alone = closed_loop_benchmark(fast=True, steps=14, **kw)  # the same loop on its own
    assert alone["people_model_mean"] == fast["people_model_mean"]
    assert alone["online_min_fde"] == pytest.approx(fast["online_min_fde"], rel=1e-6)
    assert fast["fast"] and not full["fast"] and full["people_cvm_mean"] == 0
    assert fast["people_model_mean"] + fast["people_cvm_mean"] == pytest.approx(fast["people_observed_mean"])
    for r in (fast, full):
        assert r["steps"] == 14 and r["steps_per_s"] > 0 and r["reset_s"] >= 0
        assert r["online_scored"] >= r["online_scored_relevant"]
    if fast["online_scored_relevant"] and full["online_scored_relevant"]:
        # same robot, same crowd, the same TrajICL rows: the relevant people's errors agree
        assert fast["online_min_fde_relevant"] == pytest.approx(full["online_min_fde_relevant"], rel=0.02)


def test_feature_cache_keeps_only_the_example_tokens_read(windows):
    """At example_token_stride 3 the pool's cache holds 7 of each entry's 21 tokens, and the
    predictions equal a predictor fed every step's features (the network reads the same 7)."""
    torch.manual_seed(0)
    strided = TrajICL(preset("tiny", example_token_stride=3)).eval()
    pool = ExamplePool(capacity=500, n_agents=strided.config.max_agents)
    pool.add(windows)
    pred = TrajICLPredictor(model=strided, selection="stes", pool=pool)
    past, mask = _crowd()
    out = pred.predict(past, mask)
    S, D = len(strided.config.example_token_steps), strided.config.d_model
    assert pred._pool_features(np.arange(4)).shape == (4, S, D) and S == 7
    full = pred.model.encode_examples
    _, used = pred.last_examples
    ex = pool.gather(used.ravel())
    with torch.no_grad():
        every = full(torch.from_numpy(ex.ex_traj), torch.from_numpy(ex.ex_mask)).numpy()
    assert (used >= 0).all()
    np.testing.assert_allclose(pred._pool_features(used.ravel()), every[:, list(strided.config.example_token_steps)],
                               atol=1e-5)  # encoded in batches of another size: float rounding
    assert np.isfinite(out).all()
