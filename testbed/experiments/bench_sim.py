"""Benchmark: milliseconds per 0.4 s observation step of the crowd simulator.

For N = 50, 200, 1000 pedestrians, held about constant (each flow arrives faster than people
leave, and the population cap is N), in a room with a grid of pillars (20 x 20 m for N <= 200,
sized for 0.5 ped/m^2 above that, about 45 x 45 m at N = 1000), three steppers are timed:

- ``full``: :class:`testbed.sim.Simulator` (routing, social force, wall guard, spawning, physics),
  with its compiled kernels when numba is installed (``machine.sim_compiled`` in the JSON);
- ``raw``: the floor: the same discs and obstacles in pymunk, one batch read, a goal force and one
  batch write per substep, 4 substeps (no neighbours, no routing, no spawning);
- ``pysocialforce``: the pysocialforce package at the same N (skipped if it is not installed);
- ``jupedsim``: JuPedSim (``pip install jupedsim``, the ``bench`` extra; skipped with a note when
  it is not installed) at the same room and N: its collision-free speed model at its default
  0.01 s step (40 iterations per 0.4 s observation step), the walkable area being the room minus
  the pillars, half the people walking back and forth between the west and east regions and half
  between south and north (waypoints, so the population stays N); radius 0.2 m, desired speed
  1.34 m/s. It runs fewer steps per repeat from N = 200 (and at most 3 repeats above).

Each stepper warms up, then runs ``steps`` observation steps per repeat; the reported number is
the median over repeats of the mean time per step. ``full`` and ``raw`` repeats alternate, so on a
machine shared with other work both see the same load and their ratio stays meaningful; the CPU
time of the benchmark thread (``time.thread_time``, which leaves out time spent waiting for a
core) is reported beside the wall-clock time.

Run: ``testbed bench sim [--repeats 5] [--json PATH]``.
"""

from __future__ import annotations

import math
import os
import platform
import time
from dataclasses import dataclass

import numpy as np

from testbed.experiments.report import markdown_table
from testbed.scene import Bounds, Circle, Flow, PopulationLimits, Rectangle, Region, Scene

__all__ = ["BenchResult", "bench_scene", "run_bench", "format_markdown"]

SIZES = (50, 200, 1000)


def bench_scene(n: int) -> Scene:
    """Square room with a 4 x 4 grid of pillars and four crossing flows; holds about ``n`` people."""
    side = 20.0 if n <= 200 else math.sqrt(n / 0.5) * 1.06  # the pillars and margins take ~6 %
    pillars = tuple(Circle((float(x), float(y)), 0.4)
                    for x in np.linspace(0.2 * side, 0.8 * side, 4) for y in np.linspace(0.2 * side, 0.8 * side, 4))
    w = 1.5
    regions = (
        Region("west", Rectangle((1.0, side / 2), (w, 0.8 * side))),
        Region("east", Rectangle((side - 1.0, side / 2), (w, 0.8 * side))),
        Region("south", Rectangle((side / 2, 1.0), (0.8 * side, w))),
        Region("north", Rectangle((side / 2, side - 1.0), (0.8 * side, w))),
    )
    rate = max(2.0, n / 50.0)  # per flow, above the turnover: arrivals queue, the cap holds n
    flows = (Flow("we", "west", "east", rate), Flow("ew", "east", "west", rate),
             Flow("sn", "south", "north", rate), Flow("ns", "north", "south", rate))
    return Scene(f"bench_{n}", Bounds(0.0, 0.0, side, side), pillars, regions, flows,
                 sim=PopulationLimits(max_population=n, initial_population=n),
                 description="benchmark room: pillars, four crossing flows, constant population")


@dataclass
class BenchResult:
    """ms per 0.4 s step (median over repeats) for one stepper at one N; None when skipped.
    cpu_ms_per_step: the same in CPU time of the benchmark thread."""

    stepper: str
    n: int
    ms_per_step: float | None
    mean_population: float | None = None
    note: str = ""
    cpu_ms_per_step: float | None = None


def _time_interleaved(steppers: dict, steps: int, repeats: int, warmup: int) -> dict[str, tuple[float, float]]:
    """Median (wall, CPU) ms per step of each stepper (name -> callable doing one observation step),
    the repeats of all steppers alternating."""
    for step in steppers.values():
        for _ in range(warmup):
            step()
    wall: dict[str, list[float]] = {name: [] for name in steppers}
    cpu: dict[str, list[float]] = {name: [] for name in steppers}
    for _ in range(repeats):
        for name, step in steppers.items():
            c0, t0 = time.thread_time(), time.perf_counter()
            for _ in range(steps):
                step()
            wall[name].append((time.perf_counter() - t0) / steps * 1000.0)
            cpu[name].append((time.thread_time() - c0) / steps * 1000.0)
    return {name: (float(np.median(wall[name])), float(np.median(cpu[name]))) for name in steppers}


def _time_steps(step, steps: int, repeats: int, warmup: int) -> float:
    return _time_interleaved({"only": step}, steps, repeats, warmup)["only"][0]


def _full_stepper(scene: Scene, seed: int):
    """(step, population counts) of the full simulator."""
    from testbed.sim import SimConfig, Simulator

    sim = Simulator(scene, seed=seed, config=SimConfig(record=False))
    counts: list[int] = []

    def step():
        sim.step()
        counts.append(sim.num_pedestrians)

    return step, counts


def _raw_stepper(scene: Scene, seed: int, substeps: int = 4):
    """(step, N) of the pymunk floor: same discs and obstacles, goal force towards random targets, batch I/O."""
    from testbed.sim import SimConfig, Simulator
    from testbed.sim.world import PhysicsWorld

    ref = Simulator(scene, seed=seed, config=SimConfig(record=False))  # same initial discs
    pos0, _ = ref.world.read_state()
    radii = ref.agents.radius.copy()
    rng = np.random.default_rng(seed)
    world = PhysicsWorld(scene)
    world.add(pos0, np.zeros_like(pos0), radii)
    b = scene.bounds
    lo, hi = np.array([b.xmin + 1, b.ymin + 1]), np.array([b.xmax - 1, b.ymax - 1])
    goals = rng.uniform(lo, hi, pos0.shape)
    v0, tau, mass, dt = 1.34, 0.5, world.params.mass, 0.4 / substeps

    def step():
        for _ in range(substeps):
            pos, vel = world.read_state()
            to_goal = goals - pos
            dist = np.sqrt(np.einsum("ij,ij->i", to_goal, to_goal))
            reached = dist < 1.0
            if reached.any():
                goals[reached] = rng.uniform(lo, hi, (int(reached.sum()), 2))
            e = to_goal / np.maximum(dist, 1e-9)[:, None]
            world.write_forces(mass * (v0 * e - vel) / tau)
            world.step(dt)

    return step, len(pos0)


def _bench_full_and_raw(scene: Scene, steps: int, repeats: int, warmup: int, seed: int) -> list[BenchResult]:
    """The full simulator and the raw pymunk floor at one N, timed side by side."""
    n = scene.sim.max_population
    full, counts = _full_stepper(scene, seed)
    raw, n_raw = _raw_stepper(scene, seed)
    times = _time_interleaved({"full": full, "raw": raw}, steps, repeats, warmup)
    return [BenchResult("full", n, times["full"][0], float(np.mean(counts)), cpu_ms_per_step=times["full"][1]),
            BenchResult("raw", n, times["raw"][0], float(n_raw), cpu_ms_per_step=times["raw"][1])]


def _bench_pysocialforce(scene: Scene, steps: int, repeats: int, warmup: int, seed: int) -> BenchResult:
    n = scene.sim.max_population
    import logging
    import os
    import tempfile

    # pysocialforce configures the root logger at import (DEBUG to stdout and ./file.log): import it
    # from a scratch folder and restore the logging state afterwards.
    root, cwd = logging.getLogger(), os.getcwd()
    handlers, level = list(root.handlers), root.level
    try:
        with tempfile.TemporaryDirectory() as scratch:
            os.chdir(scratch)
            logging.disable(logging.INFO)
            try:
                import pysocialforce as psf
            finally:
                logging.disable(logging.NOTSET)
                os.chdir(cwd)
    except ImportError:
        return BenchResult("pysocialforce", n, None, note="not installed (pip install pysocialforce)")
    finally:
        for h in list(root.handlers):
            if h not in handlers:
                root.removeHandler(h)
        root.setLevel(level)
    rng = np.random.default_rng(seed)
    b = scene.bounds
    pos = rng.uniform([b.xmin + 1, b.ymin + 1], [b.xmax - 1, b.ymax - 1], (n, 2))
    goal = rng.uniform([b.xmin + 1, b.ymin + 1], [b.xmax - 1, b.ymax - 1], (n, 2))
    vel = np.zeros((n, 2))
    state = np.concatenate([pos, vel, goal], axis=1)
    obstacles = [[b.xmin, b.xmax, b.ymin, b.ymin], [b.xmin, b.xmax, b.ymax, b.ymax],
                 [b.xmin, b.xmin, b.ymin, b.ymax], [b.xmax, b.xmax, b.ymin, b.ymax]]
    try:
        sim = psf.Simulator(state, obstacles=obstacles)
    except Exception as err:  # an API this bench does not know
        return BenchResult("pysocialforce", n, None, note=f"could not construct: {err}")
    # pysocialforce's default step is 0.4 s (its config); one call = one observation step.
    ms = _time_steps(lambda: sim.step(1), steps, repeats, warmup)
    return BenchResult("pysocialforce", n, ms, float(n))


def bench_jupedsim(scene: Scene, steps: int, repeats: int, warmup: int, seed: int) -> BenchResult:
    n = scene.sim.max_population
    try:
        import jupedsim as jps
    except ImportError:
        return BenchResult("jupedsim", n, None, note="not installed (pip install jupedsim, or the 'bench' extra)")
    from shapely.geometry import box

    b = scene.bounds
    walkable = box(b.xmin, b.ymin, b.xmax, b.ymax)
    if scene.obstacles:
        walkable = walkable.difference(scene.obstacle_union())
    try:
        sim = jps.Simulation(model=jps.CollisionFreeSpeedModel(), geometry=walkable)
        centre = {r.name: tuple(float(c) for c in r.shape.center) for r in scene.regions}
        journeys = []
        for a, c in (("west", "east"), ("south", "north")):
            wa, wc = sim.add_waypoint_stage(centre[a], 1.0), sim.add_waypoint_stage(centre[c], 1.0)
            journey = jps.JourneyDescription([wa, wc])
            journey.set_transition_for_stage(wa, jps.Transition.create_fixed_transition(wc))
            journey.set_transition_for_stage(wc, jps.Transition.create_fixed_transition(wa))
            journeys.append((sim.add_journey(journey), wa, wc))
        start = jps.distribute_by_number(polygon=walkable, number_of_agents=n, distance_to_agents=0.45,
                                         distance_to_polygon=0.3, seed=seed)
        for i, xy in enumerate(start):
            jid, wa, wc = journeys[i % 2]
            sim.add_agent(jps.CollisionFreeSpeedModelAgentParameters(
                position=tuple(xy), journey_id=jid, stage_id=wc if (i // 2) % 2 else wa, radius=0.2,
                desired_speed=1.34))
    except Exception as err:  # an API or geometry this bench does not know
        return BenchResult("jupedsim", n, None, note=f"jupedsim {getattr(jps, '__version__', '?')}: could not set up: {err}")
    per_step = max(1, int(round(0.4 / sim.delta_time())))

    def step():
        for _ in range(per_step):
            sim.iterate()

    ms = _time_steps(step, steps, repeats, warmup)
    return BenchResult("jupedsim", n, ms, float(sim.agent_count()),
                       note=f"jupedsim {jps.__version__}, collision-free speed model, dt {sim.delta_time():g} s")


def run_bench(sizes=SIZES, repeats: int = 5, steps: int = 20, warmup: int = 5, seed: int = 0,
              progress: bool = True) -> list[BenchResult]:
    """Time all steppers at all sizes; returns one :class:`BenchResult` per (stepper, N)."""
    results = []
    jobs = [(n, name) for n in sizes for name in ("full+raw", "pysocialforce", "jupedsim")]
    it = jobs
    if progress:
        from tqdm import tqdm

        it = tqdm(jobs, desc="bench sim", unit="job", leave=False)
    for n, name in it:
        scene = bench_scene(n)
        if name == "full+raw":
            results.extend(_bench_full_and_raw(scene, steps, repeats, warmup, seed))
        elif name == "pysocialforce":  # slow at large N: fewer steps there
            k = steps if n <= 200 else max(3, steps // 5)
            results.append(_bench_pysocialforce(scene, k, repeats, 1, seed))
        else:  # JuPedSim with pillars is slower still: fewer steps (and above N = 200 repeats) there
            k = steps if n < 200 else max(2, steps // 10)
            results.append(bench_jupedsim(scene, k, repeats if n <= 200 else min(repeats, 3), 1, seed))
    return results


def machine_info() -> dict:
    """The machine and versions; ``sim_compiled``: whether the simulator ran its numba kernels
    (:mod:`testbed.sim.compiled`: same results, faster; off without numba or with TESTBED_SIM_NUMBA=0)."""
    from testbed.sim import compiled

    try:
        numba_version = __import__("numba").__version__
    except ImportError:
        numba_version = None
    return {"platform": platform.platform(), "processor": platform.processor(), "machine": platform.machine(),
            "python": platform.python_version(), "cpu_count": os.cpu_count(),
            "numpy": np.__version__, "pymunk": __import__("pymunk").version, "numba": numba_version,
            "sim_compiled": compiled.available(),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def format_markdown(results: list[BenchResult]) -> str:
    """Markdown table of ms per step and the ratios full/raw, pysocialforce/full and jupedsim/full."""
    by = {(r.stepper, r.n): r for r in results}
    sizes = sorted({r.n for r in results})
    header = ["N", "full [ms/step]", "raw pymunk [ms/step]", "pysocialforce [ms/step]", "JuPedSim [ms/step]",
              "full / raw", "full / raw (CPU time)", "pysocialforce / full", "JuPedSim / full"]
    rows = []

    def fmt(x):
        return "skipped" if x is None else f"{x:.2f}"

    for n in sizes:
        full, raw, psf, jps = (by.get((s, n)) for s in ("full", "raw", "pysocialforce", "jupedsim"))
        f, r_, p, j = (x.ms_per_step if x else None for x in (full, raw, psf, jps))
        ratio_raw = f"{f / r_:.2f}" if f and r_ else "-"
        fc, rc = (x.cpu_ms_per_step if x else None for x in (full, raw))
        ratio_cpu = f"{fc / rc:.2f}" if fc and rc else "-"
        ratio_psf = f"{p / f:.1f}" if f and p else "-"
        ratio_jps = f"{j / f:.1f}" if f and j else "-"
        rows.append([n, fmt(f), fmt(r_), fmt(p), fmt(j), ratio_raw, ratio_cpu, ratio_psf, ratio_jps])
    lines = markdown_table(header, rows, align="r" * len(header))
    notes = sorted({(r.stepper, r.note) for r in results if r.note})
    for stepper, note in notes:
        lines.append(f"\n{stepper}: {note}")
    pops = [f"N={r.n}: {r.mean_population:.0f}" for r in results if r.stepper == "full" and r.mean_population]
    if pops:
        lines.append("\nmean population during the full runs: " + ", ".join(pops))
    return "\n".join(lines)
