"""Navigation-safety sweep (``testbed eval-nav``); the closed-loop step benchmark is in
:mod:`testbed.experiments.closed_loop_bench`.

Sweep: every (layout, density, seed, agent) is one episode of :class:`testbed.env.CrowdNavEnv`,
seeded (``reset(seed=seed)``, agent ``reset(seed)``) and independent of every other, so any single
episode can be rerun exactly (:func:`run_episode`). Episodes are jobs of :func:`testbed.parallel.run_jobs`
(local processes, Ray or serial; the same records on every backend, in job order); an episode that
fails is reported at the end and the others go on (:func:`run_episodes`).

- Fair comparison: the oracle needs the true future, which only exists when the crowd does not
  react to the robot (``privileged_future`` requires ``robot_visible=False``). With
  ``visibility="auto"`` (default) every agent runs with the invisible robot when ``mpc_oracle`` is
  among the agents, else with the visible one; ``"visible"`` / ``"invisible"`` force one; ``"both"``
  runs every non-oracle agent both ways (the oracle invisible only).
- Example pool: the wrapper empties the predictor's pool at every reset (episodes independent), and
  :class:`PrefilledPredictor` then puts back ``pool_warmup_s`` seconds of windows of the same
  layout and density simulated with a seed no episode uses (the scene's history from earlier
  visits, fully observed); the pool then grows online within the episode.
- Outputs (``out``): ``episodes.csv`` (one row per episode), ``summary.csv`` / ``summary.md`` /
  ``results.json`` (aggregates per agent x density over layouts and per agent x layout x density,
  with Wilson 95 % intervals for the rates), ``collision_rate.png``, ``time_to_goal.png``,
  ``prediction_error.png`` (online minADE/minFDE against pool size), and the targets check at
  medium density (:func:`targets_check`). ``testbed eval-nav`` also appends every finished episode
  to ``progress.jsonl`` as it goes, and resumes from it (:mod:`testbed.experiments.episode_log`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from testbed.errors import UserError
from testbed.parallel import Backend, Job, RunReport, run_jobs, torch_threads
from testbed.experiments.episode_log import EpisodeLog, episode_key
from testbed.experiments.report import markdown_table as table_lines

__all__ = [
    "DEFAULT_LAYOUTS",
    "DEFAULT_DENSITIES",
    "DEFAULT_AGENTS",
    "VISIBILITY",
    "EvalNavConfig",
    "PrefilledPredictor",
    "pool_windows",
    "make_episode_env",
    "run_episode",
    "episode_jobs",
    "run_episodes",
    "run_sweep",
    "summarise",
    "targets_check",
    "write_outputs",
]

DEFAULT_LAYOUTS = ("plaza_pillars", "obstacle_field", "station_concourse", "corridor_bidirectional",
                   "t_junction", "procedural:obstacle_field?obstacle_count=30&width=24&height=18")
"""Built-in layouts (obstacle-rich: obstacle_field, station_concourse, plaza_pillars, the procedural yard)."""
DEFAULT_DENSITIES = (0.5, 1.0, 2.0)
"""Low, medium (the targets' density), high: multipliers of every arrival rate and the population cap."""
DEFAULT_AGENTS = ("goal_seeker", "social_force", "mpc_static", "mpc_cv", "mpc_trajicl_zs", "mpc_trajicl",
                  "mpc_oracle")
VISIBILITY = ("auto", "visible", "invisible", "both")
MEDIUM_DENSITY = 1.0


@dataclass(frozen=True)
class EvalNavConfig:
    """Settings of the sweep (see the module docstring).

    layouts: scene specs; densities: multipliers; seeds: episodes per cell (seeds
    ``seed_start .. seed_start + seeds - 1``; a sweep split by seed into slices, run apart and joined
    with :func:`merge_runs`, gives the records of the whole);
    agents: names in :data:`agents.AGENTS`; visibility: one of :data:`VISIBILITY`;
    pool_warmup_s: seconds of prefilled pool history [s] (0: the pool starts empty);
    checkpoint: TrajICL checkpoint (None: the shipped one); time_limit [s]; n_max: people observed;
    fast_path: predict with the agent's predictor only the people who pass the planner's reach test
    (:mod:`testbed.env.relevance`), the rest by constant velocity (the closed loop's fast path);
    workers: default worker count of :func:`run_episodes` (None: the CPUs; an execution setting,
    it does not change any result); env: other CrowdNavEnv overrides.
    """

    layouts: tuple[str, ...] = DEFAULT_LAYOUTS
    densities: tuple[float, ...] = DEFAULT_DENSITIES
    seeds: int = 100
    seed_start: int = 0
    agents: tuple[str, ...] = DEFAULT_AGENTS
    visibility: str = "auto"
    pool_warmup_s: float = 60.0
    checkpoint: str | None = None
    time_limit: float = 50.0
    n_max: int = 16
    fast_path: bool = False
    workers: int | None = None
    env: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        from agents import AGENTS

        unknown = [a for a in self.agents if a not in AGENTS]
        if unknown:
            raise UserError(f"eval-nav: unknown agent(s) {unknown}; known: {', '.join(AGENTS)}")
        if self.visibility not in VISIBILITY:
            raise UserError(f"eval-nav: visibility must be one of {VISIBILITY}, got {self.visibility!r}")
        if self.seeds < 1 or not self.layouts or not self.densities or not self.agents:
            raise UserError("eval-nav: need seeds >= 1 and at least one layout, density and agent")
        if isinstance(self.seed_start, bool) or not isinstance(self.seed_start, int) or self.seed_start < 0:
            raise UserError(f"eval-nav: the first seed must be an integer >= 0, got {self.seed_start!r}")
        if any(not d > 0 for d in self.densities):
            raise UserError(f"eval-nav: densities must be > 0, got {list(self.densities)}")
        if self.pool_warmup_s < 0:
            raise UserError(f"eval-nav: pool warm-up must be >= 0 s, got {self.pool_warmup_s}")

    def jobs(self) -> list[dict]:
        """One dict per episode: layout, density, seed, agent, visible."""
        from agents import AGENTS

        out = []
        for agent in self.agents:
            privileged = AGENTS[agent].privileged_future
            if privileged or self.visibility == "invisible":
                modes = [False]
            elif self.visibility == "visible":
                modes = [True]
            elif self.visibility == "both":
                modes = [True, False]
            else:  # auto
                modes = [not any(AGENTS[a].privileged_future for a in self.agents)]
            if privileged and self.visibility == "visible":
                raise UserError(f"eval-nav: {agent} needs the invisible robot (privileged future); "
                                "use --visibility auto, invisible or both")
            for visible in modes:
                for layout in self.layouts:
                    for density in self.densities:
                        for seed in range(self.seed_start, self.seed_start + self.seeds):
                            out.append({"layout": layout, "density": float(density), "seed": seed,
                                        "agent": agent, "visible": visible})
        return out


class PrefilledPredictor:
    """A predictor whose ``reset`` refills its pool with fixed windows (the scene's earlier history).

    Delegates everything (``predict``, ``observe``, ``k``, an oracle's ``set_future``) to ``predictor``;
    ``windows`` go in at construction and after every ``reset``. ``encode``: a predictor with
    ``encode_pool`` (TrajICL) encodes them then, before the episode's first step (as the authors
    precompute pool features); otherwise it encodes the examples it uses as it goes.
    """

    def __init__(self, predictor, windows, encode: bool = False):
        self.predictor, self.windows, self.encode = predictor, windows, bool(encode)
        self.k = predictor.k
        self.prefill = len(windows) if windows is not None else 0
        self.reset()

    def __getattr__(self, name):  # everything else (e.g. the oracle's set_future) is the predictor's
        if name == "predictor":
            raise AttributeError(name)
        return getattr(self.predictor, name)

    def predict(self, past, mask, **kw):
        return self.predictor.predict(past, mask, **kw)

    def observe(self, windows) -> None:
        self.predictor.observe(windows)

    def reset(self) -> None:
        self.predictor.reset()
        if self.prefill:
            self.predictor.observe(self.windows)
            encode = getattr(self.predictor, "encode_pool", None) if self.encode else None
            if encode is not None:
                encode()


@lru_cache(maxsize=16)
def pool_windows(layout: str, density: float, duration_s: float):
    """Windows of ``duration_s`` of the scaled layout, simulated with a seed no episode uses."""
    from testbed.pipeline.simulate import simulate_windows
    from testbed.env.crowd_nav import CrowdNavEnv

    scene = CrowdNavEnv(scene=layout, density=density).scene
    return simulate_windows(scene, duration_s=duration_s, seed=1_000_003, warmup_s=10.0, stride=2)


def make_episode_env(layout: str, density: float, agent: str, *, visible: bool, time_limit: float = 50.0,
                     n_max: int = 16, pool_warmup_s: float = 0.0, checkpoint: str | None = None,
                     predictor=None, env_overrides: dict | None = None, fast_path: bool = False):
    """The env (wrapped with the agent's predictor when it has one) and the agent for one episode.

    predictor: use this predictor instead of the agent's registered one (e.g. a test model).
    fast_path: the wrapper's fast path (see :class:`EvalNavConfig`).
    Returns ``(env, agent)``; ``env.predictor`` (when wrapped) is a :class:`PrefilledPredictor`.
    """
    from agents import AGENTS, make_agent, make_agent_predictor
    from testbed.env import CrowdNavEnv, PredictionWrapper

    spec = AGENTS[agent]
    if spec.privileged_future and visible:
        raise UserError(f"{agent}: the oracle needs the invisible robot (visible=False)")
    env = CrowdNavEnv(scene=layout, density=density, robot_visible=visible, privileged_future=not visible,
                      time_limit=time_limit, n_max=n_max, **(env_overrides or {}))
    if spec.predictor is not None:
        if predictor is None:
            extra = {"checkpoint": checkpoint} if spec.predictor == "trajicl" and checkpoint else {}
            predictor = make_agent_predictor(agent, **extra)
        windows = pool_windows(layout, float(density), float(pool_warmup_s)) if pool_warmup_s > 0 else None
        env = PredictionWrapper(env, PrefilledPredictor(predictor, windows), reset_pool_per_episode=True,
                                fast=fast_path)
    return env, make_agent(agent, env=env)


def run_episode(layout: str, density: float, seed: int, agent: str, *, visible: bool, time_limit: float = 50.0,
                n_max: int = 16, pool_warmup_s: float = 0.0, checkpoint: str | None = None, predictor=None,
                env_overrides: dict | None = None, on_step=None, fast_path: bool = False) -> dict:
    """Run one seeded episode; returns its record (metrics, outcome, timing, online errors).

    on_step(env, agent, obs, info): called after reset and after every step (for recordings).
    Record keys: layout, density, seed, agent, visible, every :class:`~testbed.metrics.NavEpisodeMetrics`
    field, act_ms_mean / act_ms_max [ms], wall_s, pool_prefill, errors ([pool size, minADE, minFDE]
    of every scored prediction).
    """
    from testbed.env import RecordNavMetrics

    t0 = time.perf_counter()
    env, ag = make_episode_env(layout, density, agent, visible=visible, time_limit=time_limit, n_max=n_max,
                               pool_warmup_s=pool_warmup_s, checkpoint=checkpoint, predictor=predictor,
                               env_overrides=env_overrides, fast_path=fast_path)
    recorder = RecordNavMetrics(env)
    obs, info = recorder.reset(seed=seed)
    ag.reset(seed)
    if on_step is not None:
        on_step(env, ag, obs, info)
    act_times = []
    while True:
        t = time.perf_counter()
        action = ag.act(obs)
        act_times.append(time.perf_counter() - t)
        obs, _, terminated, truncated, info = recorder.step(action)
        if on_step is not None:
            on_step(env, ag, obs, info)
        if terminated or truncated:
            break
    m = info["nav_metrics"]
    appeared = bool(info.get("collision_appeared", False))
    prefill = getattr(getattr(env, "predictor", None), "prefill", 0)
    errors = [[p + prefill, a, f] for p, a, f in getattr(env, "error_history", [])]
    return {"layout": layout, "density": float(density), "seed": int(seed), "agent": agent, "visible": bool(visible),
            **m.to_dict(), "collision_appeared": appeared, "act_ms_mean": 1e3 * float(np.mean(act_times)), "act_ms_max": 1e3 * float(np.max(act_times)),
            "wall_s": time.perf_counter() - t0, "pool_prefill": int(prefill), "fast_path": bool(fast_path), "n_max": int(n_max),
            "env_overrides": dict(env_overrides or {}),
            "errors": errors}


def _episode_job(job: dict, common: dict) -> dict:
    """One episode of the sweep (a :func:`testbed.parallel.run_jobs` job): :func:`run_episode`'s record.

    TrajICL runs on one torch thread, in any process (same numbers on every backend).
    """
    from agents import AGENTS

    uses_torch = AGENTS[job["agent"]].predictor == "trajicl"
    with torch_threads(1, import_torch=uses_torch):
        return run_episode(job["layout"], job["density"], job["seed"], job["agent"], visible=job["visible"],
                           **common)


def episode_jobs(cfg: EvalNavConfig) -> list[Job]:
    """The sweep's episodes as jobs, in :meth:`EvalNavConfig.jobs` order (key: agent@visibility/layout/density/seed)."""
    common = {"time_limit": cfg.time_limit, "n_max": cfg.n_max, "pool_warmup_s": cfg.pool_warmup_s,
              "checkpoint": cfg.checkpoint, "env_overrides": dict(cfg.env), "fast_path": cfg.fast_path}
    return [Job(episode_key(j), _episode_job, (j, common)) for j in cfg.jobs()]


def run_episodes(cfg: EvalNavConfig, *, progress: bool = True, backend: Backend | str = "local",
                 log: EpisodeLog | None = None) -> tuple[list[dict], RunReport]:
    """Run every episode of ``cfg`` on ``backend`` (see :func:`testbed.parallel.run_jobs`).

    A backend without ``workers`` takes ``cfg.workers`` (None: the CPUs). A failed episode does not
    stop the others. log: skip the episodes it holds and append each new one as it finishes
    (:class:`~testbed.experiments.episode_log.EpisodeLog`; a stopped sweep resumes from it).
    Returns the records of the finished episodes in job order (never completion order), those of
    the log included, and the report of the episodes run now (``report.failures`` lists the
    episodes that did not finish).
    """
    backend = Backend.of(backend)
    if backend.workers is None and cfg.workers is not None:
        backend = dataclasses.replace(backend, workers=cfg.workers)
    jobs = episode_jobs(cfg)
    done = log.done if log is not None else {}
    on_result = (lambda _key, record: log.append(record)) if log is not None else None
    report = run_jobs([j for j in jobs if j.key not in done], backend,
                      progress="eval-nav episodes" if progress else None, on_result=on_result)
    found = log.done if log is not None else report.results  # the log's records carry their code
    return [found[j.key] for j in jobs if j.key in found], report


def run_sweep(cfg: EvalNavConfig, progress: bool = True, backend: Backend | str = "local") -> list[dict]:
    """Every episode of ``cfg``, in job order; UserError listing the failed ones if any did not finish."""
    records, report = run_episodes(cfg, progress=progress, backend=backend)
    report.raise_for_failures("eval-nav")
    return records


# -- summaries ------------------------------------------------------------------------------------
def _label(agent: str, visible: bool, both: bool) -> str:
    return f"{agent}{'' if not both else ('@visible' if visible else '@invisible')}"


def summarise(records: list[dict]) -> dict:
    """Aggregates: ``by_density`` (agent label x density, over layouts) and ``by_cell`` (agent label x
    layout x density), each a list of dicts of :func:`~testbed.metrics.aggregate_navigation` fields
    plus agent, density (and layout), act_ms_mean / act_ms_max."""
    from testbed.metrics import NavEpisodeMetrics, aggregate_navigation, wilson_interval

    names = [f.name for f in dataclasses.fields(NavEpisodeMetrics)]
    both = len({r["visible"] for r in records}) > 1
    groups: dict[tuple, list[dict]] = {}
    cells: dict[tuple, list[dict]] = {}
    for r in records:
        label = _label(r["agent"], r["visible"], both)
        groups.setdefault((label, r["density"]), []).append(r)
        cells.setdefault((label, r["layout"], r["density"]), []).append(r)

    def agg(rs: list[dict]) -> dict:
        eps = [NavEpisodeMetrics(**{n: r[n] for n in names}) for r in rs]
        out = aggregate_navigation(eps)
        n = len(rs)
        appeared = sum(bool(r.get("collision_appeared", False)) and r["outcome"] == "collision" for r in rs)
        foreseeable = sum(r["outcome"] == "collision" for r in rs) - appeared
        for name, k in (("collision_appeared", appeared), ("collision_foreseeable", foreseeable)):
            lo, hi = wilson_interval(int(k), n)
            out[name], out[f"{name}_lo"], out[f"{name}_hi"] = k / n, lo, hi
        out["act_ms_mean"] = float(np.mean([r["act_ms_mean"] for r in rs]))
        out["act_ms_max"] = float(np.max([r["act_ms_max"] for r in rs]))
        return out

    by_density = [{"agent": k[0], "density": k[1], **agg(v)} for k, v in groups.items()]
    by_cell = [{"agent": k[0], "layout": k[1], "density": k[2], **agg(v)} for k, v in cells.items()]
    return {"by_density": by_density, "by_cell": by_cell}


def targets_check(summary: dict, density: float = MEDIUM_DENSITY, agent: str = "mpc_trajicl") -> list[str]:
    """The issue's targets at ``density`` as lines ``PASS|FAIL|N/A: ...``: collision(agent) <= 0.5 x
    collision(mpc_cv) and <= collision(mpc_oracle) + 1 pp; success(agent) >= 95 %; time to goal
    within 15 % of the oracle-planner's; and whether mpc_cv collides in >= 5 % (the targets' premise)."""
    rows = {r["agent"]: r for r in summary["by_density"] if abs(r["density"] - density) < 1e-9}
    for label in list(rows):  # with both visibilities the targets are checked with the invisible robot
        if label.endswith("@invisible"):
            rows.setdefault(label[:-len("@invisible")], rows[label])
    me, cv, orc = rows.get(agent), rows.get("mpc_cv"), rows.get("mpc_oracle")
    lines = []

    def line(ok, text):
        lines.append(f"{'N/A ' if ok is None else 'PASS' if ok else 'FAIL'}: {text}")

    def pct(x):
        return f"{100 * x:.1f}%"

    if me is None:
        return [f"N/A : {agent} not in the sweep at density {density:g}"]
    if cv is not None:
        line(cv["collision"] >= 0.05, f"premise: mpc_cv collision rate {pct(cv['collision'])} >= 5%")
        line(me["collision"] <= 0.5 * cv["collision"],
             f"{agent} collision {pct(me['collision'])} <= half of mpc_cv's {pct(cv['collision'])}")
    else:
        line(None, "mpc_cv not in the sweep")
    if orc is not None:
        line(me["collision"] <= orc["collision"] + 0.01,
             f"{agent} collision {pct(me['collision'])} within 1 pp of mpc_oracle's {pct(orc['collision'])}")
        ok = None if not (math.isfinite(me["time_to_goal"]) and math.isfinite(orc["time_to_goal"])) else \
            me["time_to_goal"] <= 1.15 * orc["time_to_goal"]
        line(ok, f"{agent} time to goal {me['time_to_goal']:.2f} s within 15% of mpc_oracle's "
                 f"{orc['time_to_goal']:.2f} s")
    else:
        line(None, "mpc_oracle not in the sweep")
    line(me["success"] >= 0.95, f"{agent} success {pct(me['success'])} >= 95% "
                                f"[{pct(me['success_lo'])}, {pct(me['success_hi'])}]"
                                + (f" (mpc_oracle's: {pct(orc['success'])})" if orc is not None else ""))
    for other in ("orca", "ppo"):
        o = rows.get(other)
        if o is not None:
            line(me["collision"] < o["collision"] and me["success"] >= o["success"],
                 f"{agent} collides less than {other} ({pct(me['collision'])} vs {pct(o['collision'])}) at equal or "
                 f"better success ({pct(me['success'])} vs {pct(o['success'])})")
    for r in summary["by_density"]:
        if r["agent"] in ("mpc_oracle", "mpc_oracle@invisible"):
            interval = f" [{pct(r['collision_lo'])}, {pct(r['collision_hi'])}]" if "collision_lo" in r else ""
            line(r["collision"] <= 0.02, f"mpc_oracle collision {pct(r['collision'])}{interval} <= 2% at density "
                 f"{r['density']:g}"
                 + (f" (spawned onto the robot: {pct(r['collision_appeared'])})" if "collision_appeared" in r else ""))
    return lines


TABLE_COLUMNS = [("success", "success"), ("collision", "collision"), ("collision_human", "coll. human"),
                 ("collision_obstacle", "coll. obstacle"), ("collision_appeared", "coll. spawned onto robot"),
                 ("timeout", "timeout"), ("stalled", "stalled")]
MEAN_COLUMNS = [("time_to_goal", "time to goal [s]"), ("path_efficiency", "path eff."), ("spl", "SPL"),
                ("min_clearance", "min clear. [m]"), ("discomfort", "discomfort"),
                ("intrusion_intimate", "intimate"), ("intrusion_personal", "personal"),
                ("prediction_intrusion", "pred. intrusion"), ("jerk", "jerk [m/s^3]"),
                ("act_ms_mean", "act [ms]")]


def markdown_table(rows: list[dict], keys: tuple[str, ...] = ("agent", "density")) -> str:
    """Markdown table of summary rows: rates as ``p% [lo, hi]`` (Wilson 95 %), then the means."""
    head = list(keys) + ["n"] + [t for _, t in TABLE_COLUMNS] + [t for _, t in MEAN_COLUMNS]
    body = []
    for r in rows:
        cells = [str(r[k]) if not isinstance(r[k], float) else f"{r[k]:g}" for k in keys]
        cells.append(str(int(r["episodes"])))
        cells += [f"{100 * r[k]:.1f}% [{100 * r[k + '_lo']:.1f}, {100 * r[k + '_hi']:.1f}]" if k in r else "-"
                  for k, _ in TABLE_COLUMNS]
        cells += [f"{r[k]:.3g}" if math.isfinite(r[k]) else "-" for k, _ in MEAN_COLUMNS]
        body.append(cells)
    return "\n".join(table_lines(head, body))


def write_outputs(records: list[dict], cfg: EvalNavConfig, out: str | Path) -> dict:
    """Write the tables, JSON and plots to ``out``; returns the summary (with ``targets``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from testbed.experiments.nav_compare import comparison_table, paired_comparisons

    summary = summarise(records)
    summary["targets"] = targets_check(summary, density=target_density(cfg))
    summary["comparisons"] = paired_comparisons(records)
    plain = [{k: v for k, v in r.items() if k != "errors"} for r in records]
    with open(out / "episodes.jsonl", "w") as fh:  # full records (with the online errors): for --merge
        for r in records:
            fh.write(json.dumps(r, default=float) + "\n")
    with open(out / "episodes.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(plain[0]))
        w.writeheader()
        w.writerows(plain)
    rows = summary["by_density"] + summary["by_cell"]
    fields = ["agent", "layout", "density"] + [k for k in summary["by_density"][0] if k not in ("agent", "density")]
    with open(out / "summary.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({"layout": r.get("layout", "all"), **r})
    md = ["# Navigation safety sweep", "",
          f"layouts: {', '.join(cfg.layouts)}; densities: {', '.join(f'{d:g}' for d in cfg.densities)}; "
          f"{cfg.seeds} seeds per cell ({cfg.seed_start}-{cfg.seed_start + cfg.seeds - 1}); visibility: {cfg.visibility} (robot "
          f"{'/'.join(sorted({'visible' if r['visible'] else 'invisible' for r in records}))}); "
          f"pool warm-up {cfg.pool_warmup_s:g} s; the {cfg.n_max} nearest people observed"
          f"{'; fast path (TrajICL for the people in reach, constant velocity for the rest)' if cfg.fast_path else ''}. "
          "Rates: % [Wilson 95 % interval].", "",
          "## Per agent and density (all layouts)", "", markdown_table(summary["by_density"]), "",
          f"## Targets at density {target_density(cfg):g}", ""] + [f"- {t}" for t in summary["targets"]] + [
          "", "## Paired comparisons (same layouts, densities and seeds)", "",
          "Collision-rate difference A - B with a paired bootstrap 95 % interval; discordant episodes "
          "(A collides and B not / B collides and A not) with McNemar's exact p; time to goal over the "
          "episodes both reached.", "", comparison_table(summary["comparisons"]) if summary["comparisons"] else
          "(no pair of compared agents in this sweep)",
          "", "## Per layout", "", markdown_table(summary["by_cell"], ("agent", "layout", "density")), ""]
    (out / "summary.md").write_text("\n".join(md))
    curve = error_curve(records)
    summary["error_curve"] = curve
    with open(out / "results.json", "w") as fh:
        json.dump({"config": {**dataclasses.asdict(cfg), "layouts": list(cfg.layouts)}, "summary": summary,
                   "episodes": plain}, fh, indent=1, default=float)
    plot_results(summary, curve, out)
    return summary


def read_episodes_csv(path: str | Path) -> list[dict]:
    """The episodes of an ``episodes.csv`` (:func:`write_outputs`), the fields the comparisons read typed
    again: visible (bool), density, time_to_goal [s] (float; nan: goal not reached), seed, steps (int)."""
    out = []
    with open(path, newline="") as fh:
        for n, r in enumerate(csv.DictReader(fh), 2):
            try:
                out.append({**r, "visible": r["visible"] == "True", "density": float(r["density"]), "seed": int(r["seed"]),
                            "steps": int(r["steps"]), "time_to_goal": float(r["time_to_goal"] or "nan")})
            except (KeyError, TypeError, ValueError) as err:
                raise UserError(f"{path}:{n}: not an eval-nav episode row ({err!r})") from None
    return out


def merge_records(folders: list[str | Path]) -> tuple[list[dict], EvalNavConfig]:
    """The episodes of several sweep outputs (each folder's progress log, which also holds a stopped
    run's episodes, or its ``episodes.jsonl`` when it has none), later folders
    replacing earlier ones' records of the same episode, and a config describing their union."""
    from agents import AGENTS

    from testbed.experiments.episode_log import PROGRESS, read_records

    found: dict[tuple, dict] = {}
    for folder in folders:
        path = Path(folder) / "episodes.jsonl"
        if (Path(folder) / PROGRESS).exists():  # every episode run into the folder, a stopped run's too
            for r in read_records(Path(folder) / PROGRESS):
                found[(r["agent"], r["visible"], r["layout"], r["density"], r["seed"])] = r
            continue
        if not path.exists():
            raise UserError(f"--merge: {path} does not exist (a folder written by testbed eval-nav)")
        with open(path) as fh:
            for n, line in enumerate(fh, 1):
                try:
                    r = json.loads(line)
                    found[(r["agent"], r["visible"], r["layout"], r["density"], r["seed"])] = r
                except (ValueError, KeyError) as err:
                    raise UserError(f"{path}:{n}: not an episode record ({err})") from None
    agent_at, layout_at = ({}, {})
    for agent, _, layout, _, _ in found:
        agent_at.setdefault(agent, len(agent_at))
        layout_at.setdefault(layout, len(layout_at))
    # the order of EvalNavConfig.jobs (a log holds its episodes in completion order)
    records = [found[k] for k in sorted(found, key=lambda k: (agent_at[k[0]], not k[1], layout_at[k[2]], k[3], k[4]))]
    if not records:
        raise UserError(f"--merge: no episodes in {', '.join(map(str, folders))}")
    vis = {r["visible"] for r in records if not AGENTS.get(r["agent"], AGENTS["goal_seeker"]).privileged_future}
    cfg = EvalNavConfig(layouts=tuple(dict.fromkeys(r["layout"] for r in records)),
                        densities=tuple(sorted({r["density"] for r in records})),
                        seeds=max(r["seed"] for r in records) - min(r["seed"] for r in records) + 1,
                        seed_start=min(r["seed"] for r in records),
                        agents=tuple(dict.fromkeys(r["agent"] for r in records)),
                        visibility="both" if len(vis) > 1 else "auto",
                        pool_warmup_s=float(records[0].get("pool_warmup_s", 60.0)),
                        fast_path=all(r.get("fast_path", False) for r in records),
                        n_max=int(records[0].get("n_max", 16)), env=dict(records[0].get("env_overrides", {})))
    return records, cfg


def target_density(cfg: EvalNavConfig) -> float:
    """The density the targets are checked at: medium (1.0) when swept, else the highest swept."""
    return MEDIUM_DENSITY if MEDIUM_DENSITY in cfg.densities else max(cfg.densities)


def error_curve(records: list[dict], bins: int = 8) -> dict:
    """Online prediction error against pool size per agent: ``{agent: {"pool": [...], "min_ade": [...],
    "min_fde": [...], "count": [...]}}`` (means in log-spaced pool-size bins)."""
    out = {}
    for agent in sorted({r["agent"] for r in records}):
        e = np.array([x for r in records if r["agent"] == agent for x in r["errors"]], dtype=float).reshape(-1, 3)
        if len(e) == 0:
            continue
        edges = np.unique(np.geomspace(max(e[:, 0].min(), 1.0), max(e[:, 0].max(), 2.0), bins + 1))
        which = np.clip(np.searchsorted(edges, e[:, 0], side="right") - 1, 0, len(edges) - 2)
        rows = [(e[which == b, 0].mean(), e[which == b, 1].mean(), e[which == b, 2].mean(), int((which == b).sum()))
                for b in range(len(edges) - 1) if (which == b).any()]
        out[agent] = {"pool": [r[0] for r in rows], "min_ade": [r[1] for r in rows], "min_fde": [r[2] for r in rows],
                      "count": [r[3] for r in rows]}
    return out


def plot_results(summary: dict, curve: dict, out: Path) -> None:
    """collision_rate.png, time_to_goal.png (per agent and density) and prediction_error.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["by_density"]
    agents = list(dict.fromkeys(r["agent"] for r in rows))
    dens = sorted({r["density"] for r in rows})
    width = 0.8 / max(len(agents), 1)
    for key, fname, ylabel in (("collision", "collision_rate.png", "collision rate"),
                               ("time_to_goal", "time_to_goal.png", "time to goal [s] (successes)")):
        fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(dens) * len(agents) / 2), 4))
        for i, a in enumerate(agents):
            vals, lo, hi = [], [], []
            for d in dens:
                r = next((r for r in rows if r["agent"] == a and r["density"] == d), None)
                v = r[key] if r else np.nan
                vals.append(v)
                if key == "collision" and r:
                    lo.append(v - r["collision_lo"]), hi.append(r["collision_hi"] - v)
            x = np.arange(len(dens)) + (i - (len(agents) - 1) / 2) * width
            ax.bar(x, vals, width, label=a, yerr=[lo, hi] if key == "collision" else None, capsize=2)
        ax.set_xticks(np.arange(len(dens)), [f"density {d:g}" for d in dens])
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=120)
        plt.close(fig)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for agent, c in curve.items():
        axes[0].plot(c["pool"], c["min_ade"], marker="o", label=agent)
        axes[1].plot(c["pool"], c["min_fde"], marker="o", label=agent)
    for ax, name in zip(axes, ("minADE [m]", "minFDE [m]")):
        if curve:
            ax.set_xscale("log")
        ax.set_xlabel("pool windows at prediction time")
        ax.set_ylabel(name)
    if curve:
        axes[0].legend(fontsize=7)
    fig.suptitle("online prediction error in the closed loop")
    fig.tight_layout()
    fig.savefig(out / "prediction_error.png", dpi=120)
    plt.close(fig)
