"""Benchmark: TrajICL prediction latency against example pools of 1k, 10k and 100k windows.

One call of :meth:`TrajICLPredictor.predict` predicts ``n_peds`` (50) pedestrians of one instant of a
simulated scene, batched, with M (8) in-context examples each, on 2 torch threads. Timed per pool
size:

- ``zero-shot``: no examples (the network alone, the floor);
- ``stes``: the M most STES-similar pool windows (exact top-M from the pool's :class:`STESIndex`);
- ``pg_es``: STES top-32 candidates, one prediction, re-ranked by prediction-guided similarity
  (1 iteration, ``min_similarity``), a second prediction;
- ``retrieval``: exact STES top-M for all queries alone (``STESIndex.select``), beside the dense
  reference ``top_m(stes_scores(...))``, whose selection must be identical.

Each measurement is the median over ``repeats`` calls after one warm-up call (the warm-up fills the
pool's encoder-feature cache for the examples used; the STES index is built once per pool and its
build time is reported apart). Memory: ``ExamplePool.memory_bytes()`` before and after the feature
cache is filled, and the index's own arrays.

Pools hold realistic windows: the primaries' pasts and futures of a simulated built-in scene
(default ``plaza_crossing``, stride-1 windows); when the simulation gives fewer windows than the
largest pool, the rest are copies of random simulated windows shifted by a uniform offset in
[-2, 2] m and jittered by N(0, 0.02 m) per point (said in the output). Smaller pools are seeded
random subsets. The queries come from a separate run of the same scene (another seed).

The network is the shipped checkpoint when it exists, else a randomly initialised ``cpu`` preset
(same shapes and cost; its predictions are meaningless, its timings are not).

Run: ``python -m testbed.experiments.bench_predict [--pool-sizes 1000 10000 100000] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from testbed import T_OBS
from testbed.errors import UserError

__all__ = ["run_bench_predict", "add_arguments", "run_from_args", "format_markdown", "pool_windows",
           "query_pedestrians", "main"]

POOL_SIZES = (1000, 10000, 100000)
METHODS = ("zero-shot", "stes", "pg_es")
SHIFT_M, JITTER_M = 2.0, 0.02
SIM_SECONDS_MAX = 900.0
"""Longest simulation run for the pool [s]; more windows than it gives are perturbed copies."""


def pool_windows(n: int, *, scene: str = "plaza_crossing", seed: int = 0, n_agents: int = 8):
    """``n`` windows of ``scene`` (a WindowSet, ``n_agents`` agents each) and a note on how they were made.

    Simulates up to :data:`SIM_SECONDS_MAX` s (stride-1 windows, about 100 per simulated second in
    ``plaza_crossing``); if that is short of ``n``, tiles: copies of random windows, shifted by a
    uniform offset in [-2, 2] m and jittered by N(0, 0.02 m) on every valid point.
    """
    from scenes import resolve_scene
    from testbed.data.simulated import simulate_windows

    sc = resolve_scene(scene, seed=seed)
    duration = float(min(SIM_SECONDS_MAX, max(60.0, n / 100.0 * 1.1)))
    w = simulate_windows(sc, duration_s=duration, seed=seed, stride=1, n_max=n_agents)
    if len(w) == 0:
        raise UserError(f"bench predict: scene {scene!r} gave no complete windows in {duration:.0f} s")
    rng = np.random.default_rng(seed)
    n_sim = len(w)
    if n_sim >= n:
        note = f"{n_sim} stride-1 windows simulated ({sc.name}, {duration:.0f} s, seed {seed})"
        return w.subset(np.sort(rng.choice(n_sim, n, replace=False))), note
    extra = n - n_sim
    rows = rng.integers(0, n_sim, extra)
    copies = w.subset(rows)
    shift = rng.uniform(-SHIFT_M, SHIFT_M, (extra, 1, 1, 2)).astype(np.float32)
    jitter = rng.normal(0.0, JITTER_M, copies.traj.shape).astype(np.float32)
    copies.traj[:] = np.where(copies.mask[..., None], copies.traj + shift + jitter, 0.0)
    note = (f"{n_sim} stride-1 windows simulated ({sc.name}, {duration:.0f} s, seed {seed}) + {extra} copies "
            f"of random ones shifted by U(-{SHIFT_M:g}, {SHIFT_M:g}) m and jittered by N(0, {JITTER_M:g} m)")
    return _concat(w, copies), note


def _concat(a, b):
    from testbed.data.windows import WindowSet

    return WindowSet(np.concatenate([a.traj, b.traj]), np.concatenate([a.mask, b.mask]),
                     np.concatenate([a.primary_id, b.primary_id]), np.concatenate([a.t0, b.t0]),
                     np.concatenate([a.scene, b.scene]), list(a.scene_names), a.t_obs)


def query_pedestrians(n_peds: int, *, scene: str = "plaza_crossing", seed: int = 1):
    """Pasts ``(n_peds, T_OBS, 2)`` world [m] and masks of the pedestrians fully observed at the
    busiest step of a fresh run of ``scene`` (the first ``n_peds`` of them)."""
    from scenes import resolve_scene
    from testbed.data.simulated import simulate_tracks

    tracks = simulate_tracks(resolve_scene(scene, seed=seed), duration_s=60.0, seed=seed, warmup_s=30.0)
    full = np.stack([tracks.mask[t - T_OBS + 1 : t + 1].all(axis=0) for t in range(T_OBS - 1, len(tracks.mask))])
    t = int(np.argmax(full.sum(axis=1))) + T_OBS - 1
    who = np.nonzero(full[t - T_OBS + 1])[0]
    if len(who) < n_peds:
        raise UserError(f"bench predict: {scene!r} has at most {len(who)} fully observed pedestrians, "
                        f"fewer than --peds {n_peds}")
    past = tracks.positions[t - T_OBS + 1 : t + 1, who[:n_peds]].transpose(1, 0, 2).astype(np.float64)
    return past, np.ones(past.shape[:2], bool)


def _load_model(checkpoint):
    """(model, description): the checkpoint if given or shipped, else a random ``cpu`` preset."""
    import torch

    from testbed.predict.trajicl import TrajICL, preset
    from testbed.predict.trajicl.checkpoint import load_checkpoint
    from testbed.predict.trajicl.predictor import DEFAULT_CHECKPOINT

    path = Path(checkpoint) if checkpoint is not None else DEFAULT_CHECKPOINT
    if checkpoint is not None or path.exists():
        model, _ = load_checkpoint(path)
        return model.eval(), f"checkpoint {path}"
    torch.manual_seed(0)
    return TrajICL(preset("cpu")).eval(), f"randomly initialised 'cpu' preset (no checkpoint at {path})"


def _median_ms(fn, repeats: int) -> tuple[float, float]:
    """(median, min) wall time [ms] of ``repeats`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times)), float(np.min(times))


def machine_info() -> dict:
    import torch

    return {"platform": platform.platform(), "processor": platform.processor(), "machine": platform.machine(),
            "python": platform.python_version(), "cpu_count": os.cpu_count(), "numpy": np.__version__,
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def run_bench_predict(pool_sizes=POOL_SIZES, n_peds: int = 50, m: int = 8, repeats: int = 7, checkpoint=None,
                      json_path=None, scene: str = "plaza_crossing", seed: int = 0, threads: int = 2,
                      progress: bool = True) -> dict:
    """Time prediction and retrieval at each pool size (see the module docstring); returns a record
    with ``results`` (one row per pool size and method), ``machine``, notes and the ``markdown`` table;
    writes it as JSON to ``json_path`` when given."""
    import torch

    from testbed.predict.baselines import fill_past
    from testbed.predict.pool import ExamplePool
    from testbed.predict.selection import stes_scores, top_m
    from testbed.predict.trajicl.predictor import TrajICLPredictor

    pool_sizes = tuple(int(p) for p in pool_sizes)
    if not pool_sizes or min(pool_sizes) < 1 or n_peds < 1 or m < 1 or repeats < 1:
        raise UserError(f"bench predict: pool sizes {pool_sizes}, peds {n_peds}, m {m}, repeats {repeats} "
                        "must all be >= 1")
    old_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        model, model_note = _load_model(checkpoint)
        cfg = model.config
        say = print if progress else (lambda *a, **k: None)
        say(f"bench predict: simulating pool windows for up to {max(pool_sizes)} entries ...")
        windows, pool_note = pool_windows(max(pool_sizes), scene=scene, seed=seed, n_agents=cfg.max_agents)
        past, mask = query_pedestrians(n_peds, scene=scene, seed=seed + 1)
        queries = fill_past(past, mask)
        rng = np.random.default_rng(seed)
        results = []
        for size in pool_sizes:
            rows = np.arange(len(windows)) if size == len(windows) else np.sort(rng.choice(len(windows), size, replace=False))
            pool = ExamplePool(capacity=size, n_agents=cfg.max_agents, t_obs=cfg.t_obs, t_pred=cfg.t_pred)
            pool.add(windows.subset(rows))
            bytes_empty_cache = pool.memory_bytes()
            t0 = time.perf_counter()
            index = pool.stes_index()
            build_ms = (time.perf_counter() - t0) * 1e3
            row = {"pool_size": size, "index_build_ms": build_ms, "index_bytes": index.nbytes,
                   "pool_bytes": bytes_empty_cache}
            for method in METHODS:
                selection = "none" if method == "zero-shot" else method
                predictor = TrajICLPredictor(model=model, selection=selection, num_examples=m, pool=pool,
                                             pg_iterations=1, pg_reduce="min_similarity")
                med, best = _median_ms(lambda: predictor.predict(past, mask), repeats)
                row[f"{method}_ms"], row[f"{method}_min_ms"] = med, best
                say(f"  pool {size}: {method} {med:.1f} ms")
            row["pool_bytes_with_cache"] = pool.memory_bytes()
            row["retrieval_ms"], row["retrieval_min_ms"] = _median_ms(lambda: index.select(queries, m), repeats)
            dense = lambda: top_m(stes_scores(queries, pool.past), m)  # noqa: E731
            row["dense_retrieval_ms"], _ = _median_ms(dense, max(1, min(repeats, 3)))
            row["retrieval_exact"] = bool(np.array_equal(index.select(queries, m), dense()))
            results.append(row)
            say(f"  pool {size}: retrieval {row['retrieval_ms']:.2f} ms (dense {row['dense_retrieval_ms']:.1f} ms), "
                f"exact={row['retrieval_exact']}")
        record = {"benchmark": "predict", "unit": "ms per predict() call", "n_peds": n_peds, "m": m,
                  "repeats": repeats, "scene": scene, "model": model_note, "pool_windows": pool_note,
                  "pg_es": "1 iteration, min_similarity, 32 STES candidates",
                  "results": results, "machine": machine_info()}
        record["markdown"] = format_markdown(record)
    finally:
        torch.set_num_threads(old_threads)
    if json_path is not None:
        from testbed.experiments import write_json_record

        write_json_record(json_path, record)
    return record


def format_markdown(record: dict) -> str:
    """Markdown table of the medians, with the model, pool and machine notes under it."""
    mb = 1024.0**2
    lines = ["| pool | zero-shot [ms] | STES [ms] | PG-ES [ms] | retrieval [ms] | dense retrieval [ms] | exact "
             "| index build [ms] | pool [MiB] | pool + feature cache [MiB] | index [MiB] |",
             "|---:|---:|---:|---:|---:|---:|:---:|---:|---:|---:|---:|"]
    for r in record["results"]:
        lines.append(f"| {r['pool_size']} | {r['zero-shot_ms']:.1f} | {r['stes_ms']:.1f} | {r['pg_es_ms']:.1f} "
                     f"| {r['retrieval_ms']:.2f} | {r['dense_retrieval_ms']:.1f} | {'yes' if r['retrieval_exact'] else 'NO'} "
                     f"| {r['index_build_ms']:.0f} | {r['pool_bytes'] / mb:.1f} | {r['pool_bytes_with_cache'] / mb:.1f} "
                     f"| {r['index_bytes'] / mb:.1f} |")
    mach = record["machine"]
    lines += ["",
              f"{record['n_peds']} pedestrians per call, M={record['m']}; medians of {record['repeats']} calls after a "
              f"warm-up; PG-ES: {record['pg_es']}; retrieval = exact STES top-{record['m']} of all queries.",
              f"model: {record['model']}",
              f"pool windows: {record['pool_windows']}",
              f"machine: {mach['platform']}, {mach['cpu_count']} CPUs, torch {mach['torch']} on {mach['torch_threads']} "
              f"threads, load average {mach['load_average']}"]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``testbed bench predict`` (call :func:`run_from_args` with the parsed namespace)."""
    parser.add_argument("--pool-sizes", type=int, nargs="+", default=list(POOL_SIZES),
                        help="pool sizes to time (default 1000 10000 100000)")
    parser.add_argument("--peds", type=int, default=50, help="pedestrians per predict() call (default 50)")
    parser.add_argument("--m", type=int, default=8, help="in-context examples per pedestrian (default 8)")
    parser.add_argument("--repeats", type=int, default=7, help="timed calls per measurement, median reported (default 7)")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="TrajICL checkpoint (default: the shipped one, else a random 'cpu' preset)")
    parser.add_argument("--scene", default="plaza_crossing", help="scene spec for pool and queries (default plaza_crossing)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--json", type=Path, default=None, help="write results and machine info to this JSON file")
    parser.add_argument("--quiet", action="store_true", help="print only the table")


def run_from_args(args: argparse.Namespace) -> int:
    """Run with parsed :func:`add_arguments` options, print the markdown table; exit code 0."""
    record = run_bench_predict(tuple(args.pool_sizes), args.peds, args.m, args.repeats, args.checkpoint, args.json,
                               scene=args.scene, seed=args.seed, threads=args.threads,
                               progress=not args.quiet)
    print(record["markdown"])
    by = {r["pool_size"]: r for r in record["results"]}
    if 10000 in by:
        print(f"\ntargets at pool 10k: STES {by[10000]['stes_ms']:.1f} ms (< 50), PG-ES {by[10000]['pg_es_ms']:.1f} ms (< 100)")
    if 100000 in by:
        print(f"target at pool 100k: exact retrieval {by[100000]['retrieval_ms']:.2f} ms (< 10)")
    if args.json is not None:
        print(f"wrote {args.json}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m testbed.experiments.bench_predict",
                                     description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
