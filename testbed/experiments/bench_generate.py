"""Benchmark: scene-generation throughput (windows per second) by backend and worker count.

One fixed job list (``scenes`` procedural scenes of ``duration`` s, all families in turn, the full
shard with exports, as ``testbed generate`` makes it) is generated into a fresh folder by every
configuration: local pool with 1 and 2 workers, and Ray with 1 and 2 concurrent tasks when Ray is
installed. Configurations alternate within each repeat, so a shared machine's load falls on all of
them alike; the median over repeats is reported. Local timings include starting the worker
processes (about a second, as a user sees it); Ray is started once before timing (its start-up
is reported apart) because a cluster is normally up already. Every run's manifest is compared
against the first: they must be identical bytes.

Scaling efficiency from 1 to 2 workers = (time with 1 / time with 2) / 2.

Run: ``testbed bench generate [--scenes 16 --duration 150 --repeats 3] [--json PATH]`` (150 s is the
``testbed generate`` default).
"""

from __future__ import annotations

import hashlib
import shutil
import statistics
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from testbed.experiments.report import markdown_table

__all__ = ["GenBenchResult", "run_bench", "format_markdown"]


@dataclass
class GenBenchResult:
    backend: str
    workers: int
    seconds: float  # median wall time of one generation
    seconds_all: list
    windows: int
    windows_per_s: float
    efficiency: float | None = None  # vs the same backend with 1 worker


def _one_run(config, backend: str, workers: int) -> tuple[float, int, str]:
    from testbed.pipeline.generate import generate_dataset
    from testbed.parallel import Backend

    folder = Path(tempfile.mkdtemp(prefix="bench_generate_"))
    try:
        t0 = time.perf_counter()
        result = generate_dataset(config, folder / "data", progress=False, backend=Backend(backend, workers=workers))
        seconds = time.perf_counter() - t0
        if result.failures:
            raise RuntimeError(f"bench generate: {backend} x {workers}: {result.failures}")
        digest = hashlib.sha256((folder / "data" / "manifest.json").read_bytes()).hexdigest()
        return seconds, result.windows_written, digest
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def run_bench(scenes: int = 16, duration_s: float = 150.0, repeats: int = 3, workers: tuple[int, ...] = (1, 2),
              with_ray: bool | None = None, progress: bool = True) -> tuple[list[GenBenchResult], dict]:
    """Time every (backend, workers); returns the results and notes (Ray start-up, identical bytes)."""
    from tqdm import tqdm

    from testbed.pipeline.generate import GenerateConfig

    config = GenerateConfig(scenes=scenes, duration_s=duration_s)
    backends = ["local"]
    notes: dict = {}
    if with_ray is None:
        try:
            import ray  # noqa: F401

            with_ray = True
        except ImportError:
            with_ray = False
            notes["ray"] = "not installed (pip install 'crowd-testbed[ray]')"
    if with_ray:
        import ray

        t0 = time.perf_counter()
        ray.init(num_cpus=max(workers), include_dashboard=False, log_to_driver=False)
        notes["ray_startup_s"] = round(time.perf_counter() - t0, 2)
        backends.append("ray")
    combos = [(b, w) for b in backends for w in workers]
    times: dict = {c: [] for c in combos}
    windows: dict = {}
    digests = set()
    try:
        with tqdm(total=repeats * len(combos), desc="bench generate", disable=not progress, unit="run") as bar:
            for _ in range(repeats):
                for combo in combos:
                    seconds, n, digest = _one_run(config, *combo)
                    times[combo].append(seconds)
                    windows[combo] = n
                    digests.add(digest)
                    bar.update()
    finally:
        if with_ray:
            ray.shutdown()
    notes["identical_manifests"] = len(digests) == 1
    results = []
    for backend, w in combos:
        med = statistics.median(times[(backend, w)])
        results.append(GenBenchResult(backend, w, med, [round(t, 3) for t in times[(backend, w)]],
                                      windows[(backend, w)], windows[(backend, w)] / med))
    for r in results:
        base = next(b for b in results if b.backend == r.backend and b.workers == min(workers))
        r.efficiency = (base.seconds / r.seconds) / (r.workers / base.workers)
    return results, notes


def format_markdown(results: list[GenBenchResult]) -> str:
    body = [[r.backend, r.workers, f"{r.seconds:.2f}", f"{r.windows:,}", f"{r.windows_per_s:,.0f}", f"{r.efficiency:.2f}"]
            for r in results]
    return "\n".join(markdown_table(["backend", "workers", "median s", "windows", "windows/s", "efficiency vs 1 worker"],
                                     body, align=".rrrrr"))


def as_records(results: list[GenBenchResult]) -> list[dict]:
    return [asdict(r) for r in results]
