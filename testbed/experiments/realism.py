"""Realism of the built-in scenes: motion statistics beside real data, and sanity targets.

Every built-in scene runs at its nominal density for a duration; after a warm-up, its
:func:`~testbed.experiments.motion_stats.motion_statistics` are put beside those of ETH, HOTEL and
ZARA1. Targets (:data:`TARGETS`):

- mean speed of each scene within 0.7-1.4 m/s (the built-ins together should span that range,
  like the real scenes: ETH 1.38, HOTEL 1.04, ZARA1 1.07 m/s);
- standing share 3-30 % (people slower than 0.2 m/s at a time);
- completion >= 99 %: of the people who appeared in the first half of the run, the share that
  reached their sink (left the scene) by its end, so everyone judged had at least half the run to
  walk their route; the raw arrived / spawned ratio is reported beside it;
- obstacle penetration < 2 cm: the deepest a body (disc of its radius) reaches into an obstacle or
  through the scene bounds in any recorded frame, by the exact clearance of
  :func:`~testbed.sim.clearance.exact_clearance`.

Sampled scenes (``family_scenes`` per procedural family, group = the family's name) are measured
beside the built-ins and summarised as a spread (:func:`spread`: the range of scene mean speeds
and standing shares per group, next to the real recordings, with :data:`SPREAD_TARGETS`); the
per-scene targets above apply to the other scenes only (a sampled queue may well be slower).

ETH is read with a step of 0.4 * 10 / 6 s (its file samples every 10 video frames of a 6-frames-per-
0.4 s annotation, so one step is about 0.67 s of real time); HOTEL and ZARA1 with 0.4 s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from testbed.data.tracks import Tracks
from testbed.errors import UserError
from testbed.experiments.motion_stats import MotionStats, motion_statistics
from testbed.experiments.report import markdown_table
from testbed.scene import Scene
from testbed.sim.clearance import exact_clearance
from testbed.sim.simulator import SimConfig, Simulator

__all__ = [
    "TARGETS",
    "SPREAD_TARGETS",
    "BUILT_IN",
    "sampled_family_scenes",
    "spread",
    "REAL_DATASETS",
    "default_data_dir",
    "real_statistics",
    "tracks_from_step",
    "completion",
    "obstacle_penetration",
    "pedestrian_overlap",
    "SceneRealism",
    "RealismResult",
    "run_scene",
    "run_realism",
    "markdown_report",
]

TARGETS = {
    "speed_mean": (0.7, 1.4),
    "standing_share": (0.03, 0.30),
    "completion": (0.99, 1.0),
    "penetration_max": (0.0, 0.02),
}
"""Accepted (lo, hi) per checked quantity: [m/s], share, share, [m]."""

SPREAD_TARGETS = {"speed_mean": (0.8, 1.3), "still_share": (0.05, 0.20)}
"""Ranges that the scene-level values of the sampled scenes must span at least (the range of real
recordings, about 0.7-1.4 m/s and 3-31 % standing): [m/s], share below 0.1 m/s."""

BUILT_IN = "built-in"
"""Group of the scenes that are not sampled from a family."""


def sampled_family_scenes(n: int, families=None) -> list[tuple[str, Scene]]:
    """``n`` sampled scenes (seeds 0..n-1) of each procedural family (default: all): (family, scene)."""
    from scenes.procedural import FAMILIES, sample_scene

    return [(f, sample_scene(f, i)) for f in (families or FAMILIES) for i in range(n)]

REAL_DATASETS = {"eth": ("eth.txt", 0.4 * 10 / 6), "hotel": ("hotel.txt", 0.4), "zara1": ("zara1.txt", 0.4)}
"""Real scene -> (file in the ETH-UCY folder, true step [s])."""


def default_data_dir() -> Path:
    """``../shared/data/eth_ucy`` next to the repository."""
    return Path(__file__).resolve().parents[3] / "shared" / "data" / "eth_ucy"


def real_statistics(data_dir: str | Path | None = None) -> dict[str, MotionStats]:
    """Motion statistics of ETH, HOTEL and ZARA1 (each at its true step, see the module docstring)."""
    from testbed.data.formats import read_eth_ucy

    data_dir = Path(data_dir) if data_dir is not None else default_data_dir()
    out = {}
    for name, (file, dt) in REAL_DATASETS.items():
        path = data_dir / file
        if not path.exists():
            raise UserError(f"real data: {path} does not exist (give the ETH-UCY folder with --data)")
        out[name] = motion_statistics(read_eth_ucy(path, dt=dt))
    return out


def tracks_from_step(tracks: Tracks, step: int) -> Tracks:
    """The part of ``tracks`` from ``step`` on (:meth:`Tracks.from_step`: per-step metadata is cut
    too), keeping only tracks present in it."""
    if not 0 <= step < tracks.num_steps:
        raise ValueError(f"tracks_from_step: step {step} outside [0, {tracks.num_steps})")
    cut = tracks.from_step(step)
    return cut.select(cut.mask.any(axis=0))


def completion(tracks: Tracks, before_step: int | None = None) -> tuple[float, int]:
    """Share of the tracks that appeared before ``before_step`` (default: half the run) and left
    the scene before its last step (people leave only at their sink). Returns (share, cohort size);
    share is NaN for an empty cohort."""
    T = tracks.num_steps
    before_step = T // 2 if before_step is None else before_step
    present = tracks.mask.any(axis=0)
    first = tracks.first_appearance()
    last = T - 1 - np.argmax(tracks.mask[::-1], axis=0)
    cohort = present & (first < before_step)
    n = int(cohort.sum())
    if n == 0:
        return math.nan, 0
    return float((last[cohort] < T - 1).mean()), n


def obstacle_penetration(scene: Scene, tracks: Tracks, radii: np.ndarray | None = None) -> float:
    """Deepest overlap [m] of any body with an obstacle or the bounds over all frames (0 when none).

    radii ``(P,)`` [m] per track (default ``tracks.meta["radius"]``)."""
    radii = np.asarray(tracks.meta["radius"] if radii is None else radii, float)
    t, p = np.nonzero(tracks.mask)
    if len(t) == 0:
        return 0.0
    clearance = exact_clearance(scene, tracks.positions[t, p]) - radii[p]
    return float(max(0.0, -clearance.min()))


def pedestrian_overlap(tracks: Tracks, radii: np.ndarray | None = None) -> tuple[float, float]:
    """Overlap between bodies, r_i + r_j - d_ij [m], over all frames and pairs in contact:
    (99th percentile over overlapping pairs, maximum); (0, 0) when no pair overlaps."""
    radii = np.asarray(tracks.meta["radius"] if radii is None else radii, float)
    r_max = float(radii.max()) if len(radii) else 0.0
    overlaps = []
    for t in range(tracks.num_steps):
        cols = np.flatnonzero(tracks.mask[t])
        if len(cols) < 2:
            continue
        pts = tracks.positions[t, cols]
        pairs = cKDTree(pts).query_pairs(2 * r_max, output_type="ndarray")
        if not len(pairs):
            continue
        d = np.linalg.norm(pts[pairs[:, 0]] - pts[pairs[:, 1]], axis=1)
        o = radii[cols[pairs[:, 0]]] + radii[cols[pairs[:, 1]]] - d
        overlaps.append(o[o > 0])
    o = np.concatenate(overlaps) if overlaps else np.zeros(0)
    if not len(o):
        return 0.0, 0.0
    return float(np.percentile(o, 99)), float(o.max())


@dataclass(frozen=True)
class SceneRealism:
    """One scene's run: motion statistics (after the warm-up) and the checked quantities."""

    name: str
    stats: MotionStats
    spawned: int
    arrived: int
    completion: float
    cohort: int
    penetration_max: float
    overlap_p99: float
    overlap_max: float
    group: str = BUILT_IN

    @property
    def arrival_share(self) -> float:
        """arrived / spawned over the whole run (people still walking at the end count as not arrived)."""
        return self.arrived / self.spawned if self.spawned else math.nan

    def checks(self) -> dict[str, bool]:
        """Target name -> met."""
        values = {"speed_mean": self.stats.speed_mean, "standing_share": self.stats.standing_share,
                  "completion": self.completion, "penetration_max": self.penetration_max}
        out = {}
        for key, (lo, hi) in TARGETS.items():
            v = values[key]
            out[key] = bool(math.isfinite(v) and lo <= v <= hi) if key != "penetration_max" else bool(v < hi)
        return out

    def to_dict(self) -> dict:
        return {"name": self.name, **self.stats.as_dict(), "spawned": self.spawned, "arrived": self.arrived,
                "arrival_share": self.arrival_share, "completion": self.completion, "cohort": self.cohort,
                "penetration_max": self.penetration_max, "overlap_p99": self.overlap_p99,
                "overlap_max": self.overlap_max, "group": self.group, "checks": self.checks()}


def run_scene(scene: Scene, duration: float, warmup: float = 30.0, seed: int = 0,
              config: SimConfig | None = None, bar=None, group: str = BUILT_IN) -> SceneRealism:
    """Simulate ``scene`` for ``duration`` [s] and measure it (statistics after ``warmup`` [s])."""
    if not duration > warmup >= 0:
        raise UserError(f"realism: duration {duration} s must exceed the warm-up {warmup} s")
    cfg = config or SimConfig()
    if not cfg.record:
        cfg = dataclasses.replace(cfg, record=True)
    sim = Simulator(scene, seed, cfg)
    for _ in range(int(round(duration / cfg.obs_dt))):
        sim.step()
        if bar is not None:
            bar.update(1)
    tracks = sim.tracks()
    measured = tracks_from_step(tracks, int(round(warmup / cfg.obs_dt)))
    share, cohort = completion(tracks)
    p99, pmax = pedestrian_overlap(measured)
    return SceneRealism(scene.name, motion_statistics(measured), sim.spawned, sim.arrived, share, cohort,
                        obstacle_penetration(scene, tracks), p99, pmax, group)


@dataclass
class RealismResult:
    scenes: list[SceneRealism]
    real: dict[str, MotionStats]
    duration: float
    warmup: float
    seed: int
    config: SimConfig

    def speed_span(self) -> tuple[float, float]:
        """(lowest, highest) mean speed of the judged scenes [m/s]."""
        v = [s.stats.speed_mean for s in self.judged()]
        return (float(min(v)), float(max(v))) if v else (math.nan, math.nan)

    def judged(self) -> list[SceneRealism]:
        """The scenes held to the per-scene targets (not the sampled ones)."""
        return [s for s in self.scenes if s.group == BUILT_IN]

    @property
    def sampled(self) -> list[SceneRealism]:
        return [s for s in self.scenes if s.group != BUILT_IN]

    @property
    def passed(self) -> bool:
        ok = all(all(s.checks().values()) for s in self.judged())
        if self.sampled:
            ok = ok and all(spread(self)["sampled"]["covers"].values())
        return ok

    def to_dict(self) -> dict:
        lo, hi = self.speed_span() if self.scenes else (math.nan, math.nan)
        return {"duration": self.duration, "warmup": self.warmup, "seed": self.seed,
                "sim_config": self.config.to_dict(), "targets": {k: list(v) for k, v in TARGETS.items()},
                "passed": self.passed, "speed_span": [lo, hi], "spread": spread(self),
                "spread_targets": {k: list(v) for k, v in SPREAD_TARGETS.items()},
                "scenes": [s.to_dict() for s in self.scenes],
                "real": {name: {**st.as_dict(), "dt": REAL_DATASETS[name][1]} for name, st in self.real.items()}}


def spread(result: "RealismResult") -> dict:
    """Per group (built-in, each family, all sampled scenes, real): scene count and the (min, max)
    of scene mean speed [m/s], standing share (< 0.2 m/s) and still share (< 0.1 m/s); the
    "sampled" entry says whether its ranges cover :data:`SPREAD_TARGETS`."""
    keys = ("speed_mean", "standing_share", "still_share")

    def summary(stats: list[dict]) -> dict:
        out = {"scenes": len(stats)}
        for k in keys:
            v = [st[k] for st in stats if st.get(k) is not None and math.isfinite(st[k])]
            out[k] = [float(min(v)), float(max(v))] if v else [math.nan, math.nan]
        return out

    groups: dict[str, list[dict]] = {}
    for s in result.scenes:
        groups.setdefault(s.group, []).append(s.stats.as_dict())
    out = {g: summary(v) for g, v in groups.items()}
    sampled = [s.stats.as_dict() for s in result.sampled]
    if sampled:
        out["sampled"] = summary(sampled)
        out["sampled"]["covers"] = {k: bool(out["sampled"][k][0] <= lo and out["sampled"][k][1] >= hi)
                                    for k, (lo, hi) in SPREAD_TARGETS.items()}
    out["real"] = summary([st.as_dict() for st in result.real.values()])
    return out


def run_realism(scenes: list[Scene], duration: float = 300.0, warmup: float = 30.0, seed: int = 0,
                config: SimConfig | None = None, data_dir=None, progress: bool = False,
                groups: list[str] | None = None) -> RealismResult:
    """:func:`run_scene` for each of ``scenes`` (``groups``: each scene's group, default
    :data:`BUILT_IN`) and the real data's statistics."""
    groups = groups or [BUILT_IN] * len(scenes)
    config = config or SimConfig()
    real = real_statistics(data_dir)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(scenes) * int(round(duration / config.obs_dt)), desc="realism", unit="step")
    out = []
    for scene, group in zip(scenes, groups):
        if bar is not None:
            bar.set_postfix_str(scene.name)
        out.append(run_scene(scene, duration, warmup, seed, config, bar, group))
    if bar is not None:
        bar.close()
    return RealismResult(out, real, duration, warmup, seed, config)


_STAT_COLUMNS = [("speed_mean", "speed mean", "{:.2f}"), ("speed_median", "median", "{:.2f}"),
                 ("speed_p10", "p10", "{:.2f}"), ("speed_p90", "p90", "{:.2f}"),
                 ("standing_share", "standing", "{:.1%}"), ("turning_mean_deg", "turn [deg/step]", "{:.1f}"),
                 ("density_mean", "density [1/m^2]", "{:.2f}"), ("nn_distance_median", "nn dist [m]", "{:.2f}"),
                 ("mean_present", "present", "{:.0f}")]


def markdown_report(result: RealismResult) -> str:
    """Two tables: motion statistics (scenes and real data) and the targets per scene."""
    lines = [f"## Motion statistics (sim: {result.duration:g} s, statistics after {result.warmup:g} s; "
             "speeds [m/s])", ""]

    def row(name, stats: dict):
        return [name] + [fmt.format(stats[key]) if stats[key] is not None and math.isfinite(stats[key]) else "-"
                         for key, _, fmt in _STAT_COLUMNS]

    rows = [row(s.name, s.stats.as_dict()) for s in result.scenes]
    rows += [row(f"**{name.upper()}** (real, dt {REAL_DATASETS[name][1]:.3g} s)", st.as_dict())
             for name, st in result.real.items()]
    lines += markdown_table(["scene", *(c[1] for c in _STAT_COLUMNS)], rows)

    def mark(ok):
        return "" if ok else " FAIL"

    lo_v, hi_v = TARGETS["speed_mean"]
    lo_s, hi_s = TARGETS["standing_share"]
    lines += ["", f"## Targets: speed mean {lo_v}-{hi_v} m/s, standing {lo_s:.0%}-{hi_s:.0%}, completion >= "
              f"{TARGETS['completion'][0]:.0%}, obstacle penetration < {TARGETS['penetration_max'][1] * 100:g} cm", ""]
    rows = []
    for s in result.judged():
        c = s.checks()
        rows.append([s.name, f"{s.stats.speed_mean:.2f}{mark(c['speed_mean'])}",
                     f"{s.stats.standing_share:.1%}{mark(c['standing_share'])}", s.spawned, f"{s.arrival_share:.1%}",
                     f"{s.completion:.1%} ({s.cohort}){mark(c['completion'])}",
                     f"{s.penetration_max * 100:.2f}{mark(c['penetration_max'])}",
                     f"{s.overlap_p99 * 100:.1f} / {s.overlap_max * 100:.1f}"])
    lines += markdown_table(["scene", "speed mean", "standing", "spawned", "arrived / spawned", "completion (cohort)",
                             "penetration [cm]", "body overlap p99 / max [cm]"], rows)
    if result.judged():
        lo, hi = result.speed_span()
        lines += ["", f"Scene mean speeds span {lo:.2f}-{hi:.2f} m/s (target about {lo_v}-{hi_v})."]
    if result.sampled:
        sp = spread(result)
        lines += ["", "## Spread of scene-level statistics (min-max over scenes)", ""]
        labels = {"sampled": "**all sampled**", "real": "**real** (ETH, HOTEL, ZARA1)"}
        lines += markdown_table(
            ["group", "scenes", "mean speed [m/s]", "standing (< 0.2 m/s)", "still (< 0.1 m/s)"],
            [[labels.get(g, g), v["scenes"], f"{v['speed_mean'][0]:.2f}-{v['speed_mean'][1]:.2f}",
              f"{v['standing_share'][0]:.1%}-{v['standing_share'][1]:.1%}",
              f"{v['still_share'][0]:.1%}-{v['still_share'][1]:.1%}"] for g, v in sp.items()])
        (sv, sh), (tv, th) = SPREAD_TARGETS["speed_mean"], SPREAD_TARGETS["still_share"]
        cov = sp["sampled"]["covers"]
        lines += ["", f"Sampled scenes must span at least {sv}-{sh} m/s mean speed "
                  f"({'met' if cov['speed_mean'] else 'NOT met'}) and {tv:.0%}-{th:.0%} still share "
                  f"({'met' if cov['still_share'] else 'NOT met'})."]
    lines += ["", f"All targets met: {'yes' if result.passed else 'no'}."]
    return "\n".join(lines)
