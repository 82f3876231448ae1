"""Calibration of the crowd simulator against three empirical references.

1. Fundamental diagram (speed against density) in a unidirectional corridor 4 m wide and 44 m long,
   held against Weidmann's curve ``v(rho) = 1.34 (1 - exp(-1.913 (1/rho - 1/5.4)))`` [m/s]
   (Weidmann 1993). As in the corridor experiments of Zhang et al. 2011 (J. Stat. Mech. P06004),
   density is varied by the inflow rate (free branch) and by narrowing the exit (congested branch:
   the queue in front of the narrowing grows back through the measurement area). Per observation
   step, density = people inside a central measurement area / its area [ped/m^2] and speed = their
   mean speed [m/s] over the next step; the samples after a warm-up are binned by density.
2. Specific flow through a door: a room fed faster than its door can pass people, so a dense crowd
   waits at the door; flow = door-line crossings per second in the steady window / door width
   [ped/(m s)]. Reference band 1.2-2.2 (the literature's 1 m values cluster at 1.5-1.9; Seyfried et
   al. 2009, Kretz et al. 2006).
3. Lane formation in the bidirectional corridor: the lane order parameter :func:`lane_order` of the
   simulated positions beside its value with the walking directions shuffled among the same
   people (random mixing). Lanes show as an order well above the shuffled value.

Example::

    result = run_calibration(CalibrationSettings.quick(), seed=0)
    print(markdown_report(result))
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from testbed.data.tracks import Tracks
from testbed.scene import (
    Bounds,
    Flow,
    PedestrianParams,
    Rectangle,
    Region,
    Scene,
    PopulationLimits,
)
from testbed.sim.simulator import SimConfig, Simulator

__all__ = [
    "WEIDMANN_FREE_SPEED",
    "SPECIFIC_FLOW_RANGE",
    "weidmann_speed",
    "MeasurementArea",
    "area_density_speed",
    "FDBin",
    "bin_fundamental_diagram",
    "line_crossing_times",
    "steady_flow",
    "lane_order",
    "lane_order_series",
    "corridor_scene",
    "door_room_scene",
    "CalibrationSettings",
    "FundamentalDiagramResult",
    "DoorFlowResult",
    "LaneResult",
    "CalibrationResult",
    "run_fundamental_diagram",
    "run_door_flow",
    "run_lane_formation",
    "run_calibration",
    "markdown_report",
    "json_ready",
]

WEIDMANN_FREE_SPEED = 1.34
"""Free walking speed of Weidmann's curve [m/s]."""
WEIDMANN_GAMMA = 1.913
"""Shape constant of Weidmann's curve [ped/m^2]."""
WEIDMANN_JAM_DENSITY = 5.4
"""Density where Weidmann's curve reaches zero speed [ped/m^2]."""
FD_TOLERANCE = 0.2
"""Largest relative speed error of a density bin that still passes."""
SPECIFIC_FLOW_RANGE = (1.2, 2.2)
"""Accepted specific flow through a 1 m door [ped/(m s)]."""


def weidmann_speed(density) -> np.ndarray:
    """Weidmann's speed [m/s] at ``density`` [ped/m^2] (array or scalar); 0 at and above 5.4."""
    rho = np.asarray(density, dtype=float)
    with np.errstate(divide="ignore"):
        v = WEIDMANN_FREE_SPEED * (1.0 - np.exp(-WEIDMANN_GAMMA * (1.0 / rho - 1.0 / WEIDMANN_JAM_DENSITY)))
    return np.clip(v, 0.0, None)


# -- measurements --------------------------------------------------------------------------------


@dataclass(frozen=True)
class MeasurementArea:
    """Axis-aligned measurement rectangle [m]."""

    xmin: float
    xmax: float
    ymin: float
    ymax: float

    def __post_init__(self) -> None:
        if not (self.xmax > self.xmin and self.ymax > self.ymin):
            raise ValueError(f"MeasurementArea: empty rectangle x [{self.xmin}, {self.xmax}] y [{self.ymin}, {self.ymax}]")

    @property
    def area(self) -> float:
        """[m^2]"""
        return (self.xmax - self.xmin) * (self.ymax - self.ymin)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """``points`` ``(..., 2)`` [m] -> ``(...)`` bool (edges inclusive at min, exclusive at max)."""
        x, y = points[..., 0], points[..., 1]
        return (x >= self.xmin) & (x < self.xmax) & (y >= self.ymin) & (y < self.ymax)


def area_density_speed(tracks: Tracks, area: MeasurementArea) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Classical density and mean speed in ``area`` per step.

    For step t (0..T-2), the people inside ``area`` at t who are also observed at t+1 count:
    density = their number / area [ped/m^2]; speed = the mean of |x(t+1) - x(t)| / dt [m/s] over
    them (NaN when nobody is inside). Returns ``(density, speed, count)``, each ``(T-1,)``.
    """
    valid = tracks.mask[:-1] & tracks.mask[1:]
    inside = valid & area.contains(tracks.positions[:-1])
    count = inside.sum(axis=1)
    step_speed = np.linalg.norm(np.diff(tracks.positions, axis=0), axis=-1) / tracks.dt
    total = np.where(inside, step_speed, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return count / area.area, speed, count


@dataclass(frozen=True)
class FDBin:
    """One density bin of the fundamental diagram.

    lo, hi: bin edges [ped/m^2]; samples: number of steps in the bin; density: their mean density;
    speed: mean of their mean speeds [m/s]; reference: Weidmann's speed at ``density``;
    rel_error: (speed - reference) / reference; passed: |rel_error| <= ``FD_TOLERANCE`` (False
    when the bin has fewer than the minimum number of samples).
    """

    lo: float
    hi: float
    samples: int
    density: float
    speed: float
    reference: float
    rel_error: float
    passed: bool


def bin_fundamental_diagram(density: np.ndarray, speed: np.ndarray, edges, min_samples: int = 10,
                            tolerance: float = FD_TOLERANCE) -> list[FDBin]:
    """Bin step samples ``density`` ``(S,)`` [ped/m^2] / ``speed`` ``(S,)`` [m/s] by density.

    ``edges`` ``(B+1,)`` increasing [ped/m^2]; a sample falls in [lo, hi). NaN speeds are dropped.
    """
    density = np.asarray(density, float).ravel()
    speed = np.asarray(speed, float).ravel()
    if density.shape != speed.shape:
        raise ValueError(f"bin_fundamental_diagram: density {density.shape} and speed {speed.shape} differ")
    edges = np.asarray(edges, float)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"bin_fundamental_diagram: edges must increase, got {edges.tolist()}")
    ok = np.isfinite(speed)
    density, speed = density[ok], speed[ok]
    bins = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (density >= lo) & (density < hi)
        n = int(sel.sum())
        if n == 0:
            bins.append(FDBin(float(lo), float(hi), 0, math.nan, math.nan, math.nan, math.nan, False))
            continue
        rho, v = float(density[sel].mean()), float(speed[sel].mean())
        ref = float(weidmann_speed(rho))
        err = (v - ref) / ref
        bins.append(FDBin(float(lo), float(hi), n, rho, v, ref, err, n >= min_samples and abs(err) <= tolerance))
    return bins


def line_crossing_times(tracks: Tracks, x_line: float, y_range: tuple[float, float] | None = None) -> np.ndarray:
    """Times [s] at which tracks first cross the vertical line ``x = x_line`` in +x direction.

    A crossing is a pair of consecutive observed steps with x(t) < x_line <= x(t+1) (and, when
    ``y_range`` is given, the interpolated crossing point's y inside it); its time is interpolated
    linearly, counted from frame 0 of ``tracks``. One time per crossing track, sorted, ``(K,)``.
    """
    pos = tracks.positions
    valid = tracks.mask[:-1] & tracks.mask[1:]
    x0, x1 = pos[:-1, :, 0], pos[1:, :, 0]
    cross = valid & (x0 < x_line) & (x1 >= x_line)
    frac = np.where(cross, (x_line - x0) / np.where(cross, x1 - x0, 1.0), 0.0)
    if y_range is not None:
        y = pos[:-1, :, 1] + frac * (pos[1:, :, 1] - pos[:-1, :, 1])
        cross &= (y >= y_range[0]) & (y <= y_range[1])
    has = cross.any(axis=0)
    first = cross.argmax(axis=0)[has]
    cols = np.flatnonzero(has)
    return np.sort((first + frac[first, cols]) * tracks.dt)


def steady_flow(times: np.ndarray, start: float, end: float) -> float:
    """Crossings per second [ped/s] among ``times`` [s] in the window [start, end)."""
    if not end > start:
        raise ValueError(f"steady_flow: window [{start}, {end}) is empty")
    times = np.asarray(times, float)
    return float(((times >= start) & (times < end)).sum() / (end - start))


def lane_order(positions: np.ndarray, direction: np.ndarray, band: float = 0.4, ahead: float = 8.0,
               axis=(1.0, 0.0)) -> float:
    """Lane order parameter of one frame.

    positions ``(N, 2)`` [m]; direction ``(N,)`` +1 / -1, each person's walking sense along ``axis``
    (unit vector of the corridor). For person i, the neighbours are the others j with lateral offset
    |(x_j - x_i) . axis_perp| <= ``band`` [m] and 0 < direction_i (x_j - x_i) . axis <= ``ahead`` [m];
    phi_i = ((n_same - n_opp) / (n_same + n_opp))^2. Returns the mean of phi_i over the people with at
    least one neighbour (NaN when nobody has one). 1: everybody sees only their own kind in their
    lane ahead; random mixing of two equal streams gives about 1/n for n neighbours.
    """
    x = np.asarray(positions, float).reshape(-1, 2)
    d = np.asarray(direction, float).reshape(-1)
    if len(d) != len(x):
        raise ValueError(f"lane_order: {len(x)} positions but {len(d)} directions")
    if not np.all(np.abs(d) == 1):
        raise ValueError("lane_order: directions must be +1 or -1")
    ax = np.asarray(axis, float)
    ax = ax / np.linalg.norm(ax)
    perp = np.array([-ax[1], ax[0]])
    rel = x[None, :, :] - x[:, None, :]  # (N, N, 2): j relative to i
    along = (rel @ ax) * d[:, None]
    lateral = np.abs(rel @ perp)
    nb = (along > 0) & (along <= ahead) & (lateral <= band)
    same = d[:, None] == d[None, :]
    n_same = (nb & same).sum(axis=1)
    n_opp = (nb & ~same).sum(axis=1)
    n = n_same + n_opp
    has = n > 0
    if not has.any():
        return math.nan
    return float((((n_same - n_opp)[has] / n[has]) ** 2).mean())


def lane_order_series(tracks: Tracks, direction: np.ndarray, rng: np.random.Generator, shuffles: int = 5,
                      band: float = 0.4, ahead: float = 8.0, axis=(1.0, 0.0), region=None,
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Lane order per step of ``tracks`` and its random-mixing reference.

    direction ``(P,)`` +1 / -1 per track; region: optional :class:`MeasurementArea` restricting who
    counts. The reference is the mean over ``shuffles`` random permutations of the directions among
    the people present in the step. Returns ``(phi, phi_shuffled)``, each ``(T,)`` (NaN where undefined).
    """
    direction = np.asarray(direction)
    T = tracks.num_steps
    phi = np.full(T, np.nan)
    phi_mix = np.full(T, np.nan)
    for t in range(T):
        present = tracks.mask[t].copy()
        if region is not None:
            present &= region.contains(tracks.positions[t])
        if present.sum() < 2:
            continue
        pts, dirs = tracks.positions[t, present], direction[present]
        phi[t] = lane_order(pts, dirs, band, ahead, axis)
        vals = [lane_order(pts, rng.permutation(dirs), band, ahead, axis) for _ in range(shuffles)]
        vals = [v for v in vals if not math.isnan(v)]
        phi_mix[t] = float(np.mean(vals)) if vals else math.nan
    return phi, phi_mix


# -- scenes --------------------------------------------------------------------------------------

_WALL = 0.4  # thickness of the narrowing walls [m]


def corridor_scene(inflow: float, exit_width: float | None = None, length: float = 44.0, width: float = 4.0,
                   max_population: int = 500, pedestrians: PedestrianParams | None = None) -> Scene:
    """Unidirectional corridor x in [0, length], y in [0, width] [m], walked west to east.

    inflow: arrival rate [ped/s] at the west end (source 2 m deep); exit_width: width [m] of the
    opening in a wall 4 m before the east end (None or >= width: no narrowing); the sink is the last
    1.6 m. The default measurement area is :func:`corridor_area`.
    """
    if not inflow > 0:
        raise ValueError(f"corridor_scene: inflow must be > 0 [ped/s], got {inflow}")
    obstacles = []
    narrowing = exit_width is not None and exit_width < width
    if narrowing:
        if not exit_width > 0:
            raise ValueError(f"corridor_scene: exit_width must be > 0 [m], got {exit_width}")
        h = (width - exit_width) / 2
        xe = length - 4.0
        obstacles = [Rectangle((xe, h / 2), (_WALL, h)), Rectangle((xe, width - h / 2), (_WALL, h))]
    regions = (
        Region("west", Rectangle((1.2, width / 2), (2.0, width - 0.4))),
        Region("east", Rectangle((length - 1.0, width / 2), (1.6, width - 0.4))),
    )
    tag = f"exit {exit_width:g} m" if narrowing else "open exit"
    return Scene(
        name="calibration_corridor",
        bounds=Bounds(0.0, 0.0, length, width),
        obstacles=tuple(obstacles),
        regions=regions,
        flows=(Flow("eastbound", "west", "east", float(inflow)),),
        pedestrians=pedestrians or PedestrianParams(),
        sim=PopulationLimits(max_population=max_population, initial_population=0),
        description=f"{length:g} x {width:g} m corridor, inflow {inflow:g} ped/s, {tag}",
        source="testbed.experiments.calibrate.corridor_scene",
    )


def corridor_area(length: float = 44.0, width: float = 4.0, area_length: float = 6.0) -> MeasurementArea:
    """The corridor's measurement area: ``area_length`` [m] long, full width, centred between the
    end of the source and the narrowing."""
    centre = 0.5 * (2.2 + length - 4.0)
    return MeasurementArea(centre - area_length / 2, centre + area_length / 2, 0.0, width)


def door_room_scene(door_width: float = 1.0, inflow: float = 4.0, room: float = 10.0, hall: float = 6.0,
                    max_population: int = 250, pedestrians: PedestrianParams | None = None) -> Scene:
    """A ``room`` x ``room`` [m] room with one door of ``door_width`` [m] in its east wall (0.2 m thick,
    at x = room) into a ``hall`` [m] deep hall; people arrive at ``inflow`` [ped/s] in the back 6 m
    of the room and leave at the far side of the hall."""
    if not 0 < door_width < room:
        raise ValueError(f"door_room_scene: door_width must lie in (0, {room}) [m], got {door_width}")
    if not inflow > 0:
        raise ValueError(f"door_room_scene: inflow must be > 0 [ped/s], got {inflow}")
    lo, hi = (room - door_width) / 2, (room + door_width) / 2
    walls = (Rectangle((room, lo / 2), (0.2, lo)), Rectangle((room, (hi + room) / 2), (0.2, room - hi)))
    regions = (
        Region("room", Rectangle((3.2, room / 2), (6.0, room - 0.6))),
        Region("exit", Rectangle((room + hall - 0.9, room / 2), (1.5, room - 0.6))),
    )
    return Scene(
        name="calibration_door",
        bounds=Bounds(0.0, 0.0, room + hall, room),
        obstacles=walls,
        regions=regions,
        flows=(Flow("evacuation", "room", "exit", float(inflow)),),
        pedestrians=pedestrians or PedestrianParams(),
        sim=PopulationLimits(max_population=max_population, initial_population=0),
        description=f"{room:g} x {room:g} m room, {door_width:g} m door, inflow {inflow:g} ped/s",
        source="testbed.experiments.calibrate.door_room_scene",
    )


# -- settings and results --------------------------------------------------------------------------


@dataclass(frozen=True)
class CalibrationSettings:
    """What the calibration runs; :meth:`quick` (~1-2 min) and :meth:`full` (~10 min) are presets.

    fd_runs: (inflow [ped/s], exit width [m] or None) per corridor run; fd_duration, fd_warmup [s];
    fd_edges: density bin edges [ped/m^2]; door_widths [m] (the reference check uses 1 m),
    door_inflow [ped/s], door_duration, door_warmup [s]; seeds: how many seeds per run;
    lane_rate_scales: multipliers of the bidirectional corridor's nominal arrival rates;
    lane_duration, lane_warmup [s]; lane_band, lane_ahead [m]: see :func:`lane_order`.
    """

    fd_runs: tuple[tuple[float, float | None], ...]
    fd_duration: float
    fd_warmup: float
    door_widths: tuple[float, ...]
    door_duration: float
    door_warmup: float
    lane_rate_scales: tuple[float, ...]
    lane_duration: float
    lane_warmup: float
    seeds: int = 1
    door_inflow: float = 4.0
    fd_edges: tuple[float, ...] = (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5)
    lane_band: float = 0.4
    lane_ahead: float = 8.0
    lane_scene: str = "corridor_bidirectional"
    pedestrians: PedestrianParams | None = None

    @classmethod
    def quick(cls) -> "CalibrationSettings":
        return cls(fd_runs=((2.0, None), (4.0, None), (5.0, 2.0), (5.0, 1.2), (5.0, 0.8)), fd_duration=120.0,
                   fd_warmup=30.0, door_widths=(1.0,), door_duration=90.0, door_warmup=15.0,
                   lane_rate_scales=(1.0,), lane_duration=120.0, lane_warmup=20.0)

    @classmethod
    def full(cls) -> "CalibrationSettings":
        return cls(fd_runs=((1.5, None), (2.5, None), (3.5, None), (4.5, None), (5.0, 2.4), (5.0, 1.8),
                            (5.0, 1.4), (5.0, 1.0), (5.0, 0.7)),
                   fd_duration=240.0, fd_warmup=40.0,
                   door_widths=(0.8, 1.0, 1.2, 1.6), door_duration=150.0, door_warmup=20.0,
                   lane_rate_scales=(1.0, 2.0), lane_duration=300.0, lane_warmup=30.0, seeds=2)

    @classmethod
    def tiny(cls) -> "CalibrationSettings":
        """Seconds-long runs for smoke tests; the numbers mean little."""
        return cls(fd_runs=((3.0, None),), fd_duration=16.0, fd_warmup=4.0,
                   door_widths=(1.0,), door_duration=16.0, door_warmup=4.0,
                   lane_rate_scales=(1.0,), lane_duration=12.0, lane_warmup=2.0)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class FundamentalDiagramResult:
    """Binned fundamental diagram and the raw step samples (density [ped/m^2], speed [m/s], run index)."""

    bins: list[FDBin]
    density: np.ndarray
    speed: np.ndarray
    run: np.ndarray
    runs: list[dict]
    area: MeasurementArea

    @property
    def passed(self) -> bool:
        return all(b.passed for b in self.bins)

    def to_dict(self) -> dict:
        return {"passed": self.passed, "tolerance": FD_TOLERANCE, "area": dataclasses.asdict(self.area),
                "bins": [dataclasses.asdict(b) for b in self.bins], "runs": self.runs}


@dataclass
class DoorFlowResult:
    """Per (door width, seed): flow [ped/s], specific flow [ped/(m s)] and crossing times [s]."""

    runs: list[dict]
    crossings: list[np.ndarray]
    window: tuple[float, float]

    def specific_flow(self, width: float) -> tuple[float, float]:
        """Mean and standard deviation over seeds of the specific flow at door ``width`` [m]."""
        vals = [r["specific_flow"] for r in self.runs if abs(r["door_width"] - width) < 1e-9]
        if not vals:
            return math.nan, math.nan
        return float(np.mean(vals)), float(np.std(vals))

    @property
    def passed(self) -> bool:
        m, _ = self.specific_flow(1.0)
        return SPECIFIC_FLOW_RANGE[0] <= m <= SPECIFIC_FLOW_RANGE[1]

    def to_dict(self) -> dict:
        widths = sorted({r["door_width"] for r in self.runs})
        summary = [{"door_width": w, "specific_flow_mean": self.specific_flow(w)[0],
                    "specific_flow_std": self.specific_flow(w)[1]} for w in widths]
        return {"passed": self.passed, "reference": list(SPECIFIC_FLOW_RANGE), "window": list(self.window),
                "summary": summary, "runs": self.runs}


@dataclass
class LaneResult:
    """Lane order per (rate scale, seed) run: mean phi and mean shuffled phi after the warm-up."""

    runs: list[dict]
    series: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
    """Per run: (time (T,) [s], phi (T,), phi_shuffled (T,))."""
    snapshot: tuple[np.ndarray, np.ndarray, Bounds] | None = None
    """Positions (N, 2) [m], directions (N,) and scene bounds of the last frame of the first run."""

    @property
    def passed(self) -> bool:
        return all(r["phi"] > r["phi_shuffled"] + 0.1 for r in self.runs)

    def to_dict(self) -> dict:
        return {"passed": self.passed, "criterion": "phi > phi_shuffled + 0.1 in every run", "runs": self.runs}


@dataclass
class CalibrationResult:
    fundamental_diagram: FundamentalDiagramResult
    door_flow: DoorFlowResult
    lanes: LaneResult
    settings: CalibrationSettings
    config: SimConfig
    seed: int

    def to_dict(self) -> dict:
        return {"seed": self.seed, "settings": self.settings.to_dict(), "sim_config": self.config.to_dict(),
                "fundamental_diagram": self.fundamental_diagram.to_dict(), "door_flow": self.door_flow.to_dict(),
                "lanes": self.lanes.to_dict()}


# -- experiments ---------------------------------------------------------------------------------


def _simulate(scene: Scene, seed: int, config: SimConfig | None, duration: float, bar) -> tuple[Tracks, Simulator]:
    sim = Simulator(scene, seed, config)
    for _ in range(int(round(duration / sim.config.obs_dt))):
        sim.step()
        if bar is not None:
            bar.update(1)
    return sim.tracks(), sim


def _bar(total_steps: int, desc: str, progress: bool):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total_steps, desc=desc, unit="step", leave=False)


def _steps(duration: float, config: SimConfig | None) -> int:
    return int(round(duration / (config or SimConfig()).obs_dt))


def run_fundamental_diagram(settings: CalibrationSettings, config: SimConfig | None = None, seed: int = 0,
                            progress: bool = False) -> FundamentalDiagramResult:
    """Corridor runs of ``settings.fd_runs`` x ``settings.seeds``; samples after ``fd_warmup``."""
    area = corridor_area()
    jobs = [(inflow, exit_w, seed + s) for inflow, exit_w in settings.fd_runs for s in range(settings.seeds)]
    bar = _bar(len(jobs) * _steps(settings.fd_duration, config), "fundamental diagram", progress)
    dens, spd, run_idx, runs = [], [], [], []
    for k, (inflow, exit_w, s) in enumerate(jobs):
        tracks, sim = _simulate(corridor_scene(inflow, exit_w, pedestrians=settings.pedestrians), s, config, settings.fd_duration, bar)
        rho, v, _ = area_density_speed(tracks, area)
        keep = (np.arange(len(rho)) * tracks.dt >= settings.fd_warmup) & np.isfinite(v)
        dens.append(rho[keep])
        spd.append(v[keep])
        run_idx.append(np.full(int(keep.sum()), k))
        runs.append({"inflow": inflow, "exit_width": exit_w, "seed": s, "spawned": sim.spawned,
                     "arrived": sim.arrived, "density_mean": float(rho[keep].mean()) if keep.any() else math.nan,
                     "speed_mean": float(v[keep].mean()) if keep.any() else math.nan})
    if bar is not None:
        bar.close()
    density, speed = np.concatenate(dens), np.concatenate(spd)
    bins = bin_fundamental_diagram(density, speed, settings.fd_edges)
    return FundamentalDiagramResult(bins, density, speed, np.concatenate(run_idx), runs, area)


def run_door_flow(settings: CalibrationSettings, config: SimConfig | None = None, seed: int = 0,
                  progress: bool = False) -> DoorFlowResult:
    """Room-and-door runs for every ``settings.door_widths`` x ``settings.seeds``."""
    window = (settings.door_warmup, settings.door_duration)
    jobs = [(w, seed + s) for w in settings.door_widths for s in range(settings.seeds)]
    bar = _bar(len(jobs) * _steps(settings.door_duration, config), "door flow", progress)
    runs, crossings = [], []
    for width, s in jobs:
        scene = door_room_scene(width, settings.door_inflow, pedestrians=settings.pedestrians)
        tracks, sim = _simulate(scene, s, config, settings.door_duration, bar)
        door_x = scene.obstacles[0].center[0]  # the door's wall
        times = line_crossing_times(tracks, door_x)
        flow = steady_flow(times, *window)
        crossings.append(times)
        runs.append({"door_width": width, "seed": s, "crossings": int(len(times)), "flow": flow,
                     "specific_flow": flow / width, "spawned": sim.spawned, "queued_at_end": len(sim.spawner.queue)})
    if bar is not None:
        bar.close()
    return DoorFlowResult(runs, crossings, window)


def _flow_directions(scene: Scene, tracks: Tracks, axis=(1.0, 0.0)) -> np.ndarray:
    """+1 / -1 per track: the sense along ``axis`` from its flow's source to its sink."""
    ax = np.asarray(axis, float)
    sense = []
    for f in scene.flows:
        d = np.subtract(scene.region(f.sink).center, scene.region(f.source).center) @ ax
        sense.append(1 if d >= 0 else -1)
    return np.asarray(sense)[tracks.meta["flow"]]


def run_lane_formation(settings: CalibrationSettings, config: SimConfig | None = None, seed: int = 0,
                       progress: bool = False) -> LaneResult:
    """Bidirectional corridor (``settings.lane_scene``) at each rate scale; lane order after the warm-up.

    Only people in the corridor's middle (1.5 m from either end, where they spawn and leave) count.
    """
    from scenes import resolve_scene

    base = resolve_scene(settings.lane_scene)
    if settings.pedestrians is not None:
        base = dataclasses.replace(base, pedestrians=settings.pedestrians)
    b = base.bounds
    middle = MeasurementArea(b.xmin + 2.5, b.xmax - 2.5, b.ymin, b.ymax)
    jobs = [(scale, seed + s) for scale in settings.lane_rate_scales for s in range(settings.seeds)]
    bar = _bar(len(jobs) * _steps(settings.lane_duration, config), "lane formation", progress)
    runs, series, snapshot = [], [], None
    for scale, s in jobs:
        scene = base
        if scale != 1.0:
            mix = tuple((f.name, scale * base.domain.rate_multiplier(f.name)) for f in base.flows)
            scene = dataclasses.replace(base, domain=dataclasses.replace(base.domain, flow_mix=mix),
                                        sim=dataclasses.replace(base.sim, max_population=int(base.sim.max_population * scale)))
        tracks, sim = _simulate(scene, s, config, settings.lane_duration, bar)
        direction = _flow_directions(scene, tracks)
        rng = np.random.default_rng([seed, s, int(scale * 1000)])
        phi, phi_mix = lane_order_series(tracks, direction, rng, band=settings.lane_band,
                                         ahead=settings.lane_ahead, region=middle)
        time = np.arange(tracks.num_steps) * tracks.dt
        after = (time >= settings.lane_warmup) & np.isfinite(phi) & np.isfinite(phi_mix)
        present = tracks.mask[after].sum(axis=1)
        runs.append({"rate_scale": scale, "seed": s, "phi": float(np.mean(phi[after])) if after.any() else math.nan,
                     "phi_shuffled": float(np.mean(phi_mix[after])) if after.any() else math.nan,
                     "mean_present": float(present.mean()) if after.any() else math.nan})
        series.append((time, phi, phi_mix))
        if snapshot is None:
            t = tracks.num_steps - 1
            inside = tracks.mask[t]
            snapshot = (tracks.positions[t, inside], direction[inside], b)
    if bar is not None:
        bar.close()
    return LaneResult(runs, series, snapshot)


def run_calibration(settings: CalibrationSettings, config: SimConfig | None = None, seed: int = 0,
                    progress: bool = False) -> CalibrationResult:
    """All three calibration experiments with one simulator ``config`` (default :class:`SimConfig`)."""
    config = config or SimConfig()
    return CalibrationResult(
        fundamental_diagram=run_fundamental_diagram(settings, config, seed, progress),
        door_flow=run_door_flow(settings, config, seed, progress),
        lanes=run_lane_formation(settings, config, seed, progress),
        settings=settings, config=config, seed=seed,
    )


def json_ready(obj):
    """``obj`` with numpy scalars/arrays turned into Python values and NaN/inf into None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def _mark(ok: bool) -> str:
    return "pass" if ok else "FAIL"


def markdown_report(result: CalibrationResult) -> str:
    """The three tables (fundamental diagram, door flow, lanes) as markdown."""
    fd, door, lanes = result.fundamental_diagram, result.door_flow, result.lanes
    lines = [f"## Fundamental diagram (corridor 4 x 44 m, area x [{fd.area.xmin:g}, {fd.area.xmax:g}] m) "
             f"vs Weidmann, tolerance {FD_TOLERANCE:.0%}: {_mark(fd.passed)}", "",
             "| density bin [ped/m^2] | samples | density | sim speed [m/s] | Weidmann [m/s] | rel. error | |",
             "|---|---|---|---|---|---|---|"]
    for b in fd.bins:
        if b.samples == 0:
            lines.append(f"| {b.lo:.2f}-{b.hi:.2f} | 0 | - | - | - | - | no data |")
        else:
            lines.append(f"| {b.lo:.2f}-{b.hi:.2f} | {b.samples} | {b.density:.2f} | {b.speed:.2f} | "
                         f"{b.reference:.2f} | {b.rel_error:+.0%} | {_mark(b.passed)} |")
    lo, hi = SPECIFIC_FLOW_RANGE
    lines += ["", f"## Specific flow through a door (steady window {door.window[0]:g}-{door.window[1]:g} s), "
              f"reference for 1 m: {lo}-{hi} ped/(m s): {_mark(door.passed)}", "",
              "| door width [m] | runs | flow [ped/s] | specific flow [ped/(m s)] |", "|---|---|---|---|"]
    for w in sorted({r["door_width"] for r in door.runs}):
        flows = [r["flow"] for r in door.runs if r["door_width"] == w]
        m, s = door.specific_flow(w)
        lines.append(f"| {w:g} | {len(flows)} | {np.mean(flows):.2f} | {m:.2f} +- {s:.2f} |")
    lines += ["", f"## Lane formation ({result.settings.lane_scene}): {_mark(lanes.passed)}", "",
              "| rate scale | seed | people present | phi | phi shuffled (random mixing) |", "|---|---|---|---|---|"]
    for r in lanes.runs:
        lines.append(f"| {r['rate_scale']:g} | {r['seed']} | {r['mean_present']:.0f} | {r['phi']:.2f} | "
                     f"{r['phi_shuffled']:.2f} |")
    return "\n".join(lines)
