"""Real-data evaluation of predictors with the TrajICL protocol.

Per file (one scene): windows of 9 observed + 12 future steps (primary present at all 21 steps);
identities sorted by first appearance, the windows of the earliest 80% form the example pool, those
of the latest 20% are the queries (:func:`~testbed.data.windows.split_by_first_appearance`).
Causality is not enforced in this offline protocol (pool windows may end after a query's present).
Each predictor is reset, observes the pool, then predicts every query; a query at start step t0 is
predicted together with everyone observed in its 9 past steps (so interaction-aware predictors see
the neighbours), and minADE_K / minFDE_K [m] are averaged over the queries.

Several files and predictors (:func:`evaluate_files`): each (file, predictor) pair is one job of
:func:`testbed.parallel.run_jobs`; the job reads its file and builds its predictor from the spec
string (:func:`build_predictor`) in the worker, so nothing holding a torch model is pickled. Results
come back file-major, then in the order the predictors were given, on every backend.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from testbed import T_OBS, T_PRED
from testbed.data.tracks import Tracks
from testbed.data.windows import extract_windows, split_by_first_appearance
from testbed.errors import UserError
from testbed.metrics import min_ade, min_fde
from testbed.parallel import Job, RunReport, run_jobs, torch_threads
from testbed.predict.protocol import Predictor

__all__ = ["PAPER_RESULTS", "TRAJICL_VARIANTS", "FileResult", "check_predictor_spec", "build_predictor",
           "evaluate_tracks", "evaluate_file", "evaluate_files", "paper_reference", "markdown_table",
           "plot_results", "write_json"]

PAPER_RESULTS = {
    # method -> scene -> (minADE20, minFDE20) [m], TrajICL paper, ETH-UCY table (appendix)
    "TrajICL (paper)": {"eth": (0.34, 0.64), "hotel": (0.10, 0.13), "zara1": (0.21, 0.40)},
    "Social-Transmotion zero-shot (paper)": {"eth": (0.42, 0.79), "hotel": (0.11, 0.19), "zara1": (0.30, 0.58)},
}


@dataclass
class FileResult:
    """Scores of one predictor on one file."""

    file: str
    scene: str
    predictor: str
    min_ade: float
    min_fde: float
    n_queries: int
    n_pool: int
    k: int
    seconds: float
    per_query_ade: list = field(default_factory=list, repr=False)


TRAJICL_VARIANTS = {
    "pg_es": {"selection": "pg_es", "pg_reduce": "min_similarity"},
    "pg_es_max": {"selection": "pg_es", "pg_reduce": "max_similarity"},
    "stes": {"selection": "stes"},
    "random": {"selection": "random"},
    "none": {"selection": "none"},
}
"""``trajicl@VARIANT``: how the examples are chosen (``none`` = zero-shot)."""
SEEDED_BASELINES = ("cvm_s", "knn_stes", "mix")
"""Registry names that take the run's ``seed``."""


def check_predictor_spec(spec: str) -> None:
    """UserError when ``spec`` (see :func:`build_predictor`) names no predictor that can run on files.

    Checks names, the TrajICL variant and that a checkpoint file exists and loads (its shapes are
    checked before any weights are allocated).
    """
    from testbed.predict import PREDICTORS

    name, _, arg = spec.partition(":")
    if name.split("@")[0] == "trajicl":
        variant = name.partition("@")[2] or "pg_es"
        if variant not in TRAJICL_VARIANTS:
            raise UserError(f"--predictors: unknown TrajICL variant {variant!r} in {spec!r}; "
                            f"known: {', '.join(TRAJICL_VARIANTS)}")
        if arg and not Path(arg).exists():
            raise UserError(f"--predictors: checkpoint {arg} does not exist")
        if arg:  # a bad checkpoint fails here in one line, not in every job
            from testbed.predict.trajicl.checkpoint import load_checkpoint

            load_checkpoint(arg)
        return
    if arg:
        raise UserError(f"--predictors: {name!r} takes no ':' argument (got {spec!r})")
    if name == "oracle":
        raise UserError("--predictors: the oracle needs a simulator and cannot run on files")
    if name not in PREDICTORS:
        raise UserError(f"--predictors: unknown predictor {name!r}; known: {', '.join(sorted(PREDICTORS))}")


def build_predictor(spec: str, seed: int = 0) -> Predictor:
    """A predictor from ``NAME`` (a :data:`testbed.predict.PREDICTORS` name) or
    ``trajicl[@VARIANT][:CHECKPOINT]`` (default variant PG-ES, default checkpoint the shipped one).

    seed: for the sampling predictors (:data:`SEEDED_BASELINES` and TrajICL's random selection).
    Names added with ``register_predictor`` exist only in the process that added them (not in
    spawned or Ray workers).
    """
    from testbed.predict import make_predictor

    check_predictor_spec(spec)
    name, _, arg = spec.partition(":")
    if name.split("@")[0] == "trajicl":
        variant = name.partition("@")[2] or "pg_es"
        kwargs = {"checkpoint": arg} if arg else {}
        return make_predictor("trajicl", seed=seed, **kwargs, **TRAJICL_VARIANTS[variant])
    if name in SEEDED_BASELINES:
        return make_predictor(name, seed=seed)
    return make_predictor(name)


def paper_reference(path: str | Path) -> str | None:
    """The paper's scene key ("eth", "hotel", "zara1") when the file's name names it, else None."""
    stem = Path(path).stem.lower()
    for key in ("hotel", "zara1", "eth"):
        if key in stem and not (key == "eth" and "hotel" in stem):
            return key
    return None


def usable_windows(tracks: Tracks, file: str = "", frac: float = 0.8, t_obs: int = T_OBS, t_pred: int = T_PRED):
    """``(pool, queries)`` windows of one scene under the protocol; UserError naming the file when
    nothing can be scored (no full window, or none of a query identity), instead of a ``nan`` result."""
    windows = extract_windows(tracks, t_obs=t_obs, t_pred=t_pred, scene=Path(file).stem)
    pool, queries = split_by_first_appearance(windows, frac)
    if len(queries) == 0:
        raise UserError(f"{file}: no usable windows: {len(windows)} full {t_obs}+{t_pred}-step window(s) in "
                        f"{tracks.num_tracks} track(s), none of a query identity (the latest {1 - frac:.0%}); "
                        f"nothing to score")
    return pool, queries


def evaluate_tracks(tracks: Tracks, predictors: dict[str, Predictor], *, file: str = "", frac: float = 0.8,
                    t_obs: int = T_OBS, t_pred: int = T_PRED, progress: bool = False,
                    query_stride: int = 1) -> list[FileResult]:
    """Evaluate each predictor on one scene with the protocol of the module docstring.

    query_stride: keep the queries of every n-th distinct start step only (a cheaper estimate on
    long recordings; 1 keeps all).
    """
    pool, queries = usable_windows(tracks, file, frac, t_obs, t_pred)
    if query_stride > 1:
        queries = queries.subset(np.isin(queries.t0, np.unique(queries.t0)[::query_stride]))
    col_of = {int(i): c for c, i in enumerate(tracks.ids)}
    starts = np.unique(queries.t0)
    results = []
    for name, predictor in predictors.items():
        t_start = time.perf_counter()
        predictor.reset()
        predictor.observe(pool)
        pred = np.zeros((len(queries), predictor.k, t_pred, 2))
        it = starts
        if progress:
            from tqdm import tqdm

            it = tqdm(starts, desc=f"{Path(file).name} {name}", leave=False)
        for t0 in it:
            rows = np.nonzero(queries.t0 == t0)[0]
            seg_mask = tracks.mask[t0 : t0 + t_obs]
            present = np.nonzero(seg_mask.any(0))[0]
            past = tracks.positions[t0 : t0 + t_obs, present].transpose(1, 0, 2)
            out = predictor.predict(past, seg_mask[:, present].T)
            where = np.searchsorted(present, [col_of[int(i)] for i in queries.primary_id[rows]])
            pred[rows] = out[where]
        gt = queries.primary_future.astype(np.float64)
        ade, fde = min_ade(pred, gt), min_fde(pred, gt)
        results.append(FileResult(str(file), paper_reference(file) or Path(file).stem, name,
                                  float(ade.mean()) if len(ade) else float("nan"),
                                  float(fde.mean()) if len(fde) else float("nan"),
                                  len(queries), len(pool), predictor.k, time.perf_counter() - t_start,
                                  [float(a) for a in ade]))
    return results


def evaluate_file(file: str, spec: str, seed: int = 0, frac: float = 0.8, query_stride: int = 1) -> FileResult:
    """One job of :func:`evaluate_files`: read ``file``, build predictor ``spec``, evaluate it there.

    A TrajICL predictor runs on one torch thread (the same numbers on every backend).
    """
    from testbed.data.formats import read_tracks

    with torch_threads(1, import_torch=spec.startswith("trajicl")):
        predictor = build_predictor(spec, seed)
        [result] = evaluate_tracks(read_tracks(file), {spec: predictor}, file=str(file), frac=frac,
                                   query_stride=query_stride)
    return result


def evaluate_files(files, specs, *, seed: int = 0, frac: float = 0.8, query_stride: int = 1,
                   progress: bool = True, backend: str = "local", workers: int | None = None,
                   address: str | None = None, retries: int = 2,
                   timeout_s: float | None = None) -> tuple[list[FileResult], RunReport]:
    """Every predictor spec on every file, one job per (file, spec) pair on ``backend``.

    files: tracks files (see :func:`testbed.data.formats.read_tracks`); specs: :func:`build_predictor`
    strings (repeated files or specs are evaluated once). Bad specs and missing files raise a
    UserError before any job starts. Returns the finished results file-major, then in ``specs``
    order, and the run's report (``report.failures``: the pairs that did not finish).
    """
    files = list(dict.fromkeys(str(f) for f in files))
    specs = list(dict.fromkeys(specs))
    if not specs:
        raise UserError("--predictors: no predictor named")
    if not 0 < frac < 1:
        raise UserError(f"--frac: {frac} must lie strictly between 0 and 1")
    for spec in specs:
        check_predictor_spec(spec)
    from testbed.data.formats import read_tracks

    for f in files:
        if not Path(f).is_file():
            raise UserError(f"{f}: file not found")
        usable_windows(read_tracks(f), f, frac)  # a bad file fails here, in one line, before any job
    jobs = [Job(f"{f} {spec}", evaluate_file, (f, spec, seed, frac, query_stride)) for f in files for spec in specs]
    report = run_jobs(jobs, backend=backend, workers=workers, address=address, retries=retries,
                      timeout_s=timeout_s,
                      progress="eval-pred (file, predictor) jobs" if progress else None)
    return list(report.results.values()), report


def markdown_table(results: list[FileResult]) -> str:
    """Markdown table minADE/minFDE per file and predictor, with the paper's numbers where they apply."""
    names = list(dict.fromkeys(r.predictor for r in results))
    files = list(dict.fromkeys(r.file for r in results))
    refs = list(PAPER_RESULTS)
    head = "| file | queries | pool | " + " | ".join(f"{n} (K={_k(results, n)})" for n in names)
    head += " | " + " | ".join(refs) + " |"
    lines = [head, "|" + "---|" * (3 + len(names) + len(refs))]
    for f in files:
        row = {r.predictor: r for r in results if r.file == f}
        any_r = next(iter(row.values()))
        key = paper_reference(f)
        cells = [f"{row[n].min_ade:.3f} / {row[n].min_fde:.3f}" if n in row else "" for n in names]
        paper = [("%.2f / %.2f" % PAPER_RESULTS[m][key]) if key in PAPER_RESULTS[m] else "" for m in refs]
        lines.append(f"| {Path(f).name} | {any_r.n_queries} | {any_r.n_pool} | " + " | ".join(cells + paper) + " |")
    return "\n".join(lines) + "\n\nminADE / minFDE [m] over K modes; paper columns: minADE20 / minFDE20."


def _k(results, name) -> int:
    return next(r.k for r in results if r.predictor == name)


def write_json(results: list[FileResult], path: str | Path, config: dict | None = None) -> None:
    """Write the results (and the run's configuration) as JSON."""
    payload = {"config": config or {}, "paper": {m: {s: list(v) for s, v in d.items()} for m, d in PAPER_RESULTS.items()},
               "results": [asdict(r) for r in results]}
    from testbed.data.formats import write_bytes_atomic

    write_bytes_atomic(Path(path), json.dumps(payload, indent=2).encode())


def plot_results(results: list[FileResult], path: str | Path) -> None:
    """Grouped bar plot of minADE and minFDE per file and predictor (paper values hatched) -> PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r.predictor for r in results))
    files = list(dict.fromkeys(r.file for r in results))
    series = names + [m for m in PAPER_RESULTS if any(paper_reference(f) in PAPER_RESULTS[m] for f in files)]
    fig, axes = plt.subplots(1, 2, figsize=(4 + 2.2 * len(files), 4), squeeze=False)
    width = 0.8 / max(1, len(series))
    for ax, metric in zip(axes[0], ("min_ade", "min_fde")):
        for j, s in enumerate(series):
            vals = []
            for f in files:
                if s in names:
                    r = next((r for r in results if r.file == f and r.predictor == s), None)
                    vals.append(getattr(r, metric) if r else np.nan)
                else:
                    v = PAPER_RESULTS[s].get(paper_reference(f))
                    vals.append(v[0 if metric == "min_ade" else 1] if v else np.nan)
            ax.bar(np.arange(len(files)) + (j - (len(series) - 1) / 2) * width, vals, width, label=s,
                   hatch="//" if s not in names else None)
        ax.set_xticks(np.arange(len(files)), [Path(f).stem for f in files])
        ax.set_ylabel(("minADE" if metric == "min_ade" else "minFDE") + " [m]")
    axes[0][1].legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
