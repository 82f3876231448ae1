"""Procedural layout families: parameters and a seed in, a validated :class:`~testbed.scene.Scene` out.

Each family is a :class:`Family` (callable as ``family(rng_or_seed, **params) -> Scene``) in the
registry :data:`FAMILIES`. Parameters left out take their default; :func:`sample_scene` instead draws
every parameter not given from its documented range (uniform; integers inclusive), then builds the
layout with the same generator, so one seed names one scene::

    from scenes.procedural import FAMILIES, sample_scene
    scene = sample_scene("corridor", seed=3, width=4.0)     # other parameters drawn from ranges
    scene = FAMILIES["bottleneck"](7, door_width=1.2)       # other parameters at their defaults

Every family takes ``density`` (default 1.0, sampled in [0.5, 1.5]), a multiplier of all arrival
rates; at 1.0 the rates are moderate (the crowd reaches its goals). Every scene is built as a
TOML-shaped dict and passed through :func:`testbed.scene.parse_scene`, so it satisfies the same
checks as a scene file; layouts are constructed so that they always do (obstacles kept apart by at
least :data:`MIN_GAP`, regions kept clear). ``Scene.source`` holds the spec that rebuilds the scene,
e.g. ``procedural:corridor?length=30&width=4&...&seed=3`` (see :func:`scenes.resolve_scene`).

Families and their randomised quantities (ranges are those of :func:`sample_scene`):

corridor
    A straight corridor, walked both ways; optional boxes against the side walls and a notice board
    where some people stop. length [m] 15-50, width [m] 2.5-8, bidirectional_share (fraction of
    arrivals walking westbound) 0-0.5, side_obstacles (count) 0-6, stop_probability 0-0.1.
    Total arrival rate 0.12 ped/(m s) x width x density.
    Side boxes: length U(0.5, 2) m, depth U(0.1, 0.2) x width, x positions uniform, not overlapping.
bottleneck
    A room emptying through ``door_count`` doors in its east wall into a 6 m deep hall.
    room_width [m] 8-20, room_depth [m] 6-15, door_width [m] 0.8-1.6, door_count 1-3,
    initial_density (people in the room at t=0) [ped/m^2] 0-1. Doors are evenly spaced.
    Arrival rate: 0.5 x density x 1.5 ped/(m s) x total door width.
obstacle_field
    A yard with obstacles placed uniformly at random, at least MIN_GAP apart and clear of the
    entrance strips, crossed east-west and north-south. width [m] 20-40, height [m] 15-30,
    obstacle_count 5-40, size_min [m] 0.4-1.0, size_max [m] 1.0-3.0, shapes "mixed" | "circle" |
    "rectangle" | "polygon" (sampled: "mixed"), stop_probability 0-0.1. Shapes: circles of diameter s,
    rectangles s x U(0.3, 1) s at a uniform angle, star-shaped polygons of 3-7 vertices at radii
    U(0.6, 1) s/2; s ~ U(size_min, size_max). Fewer obstacles are placed when no room is left
    (the description says how many). Total arrival rate 0.02 ped/(m s) x (width + height) x density.
crossing
    A square plaza crossed by ``flow_count`` flows whose axes are spread evenly over 180 degrees
    (uniform jitter of a quarter step; each walked either way, sink direction jittered by up to
    0.4 rad), with an optional square grid of round pillars and a kiosk.
    size [m] 15-40, flow_count 2-6, pillar_grid (pillars per side, 0 = none) 0-5, pillar_radius [m]
    0.2-0.6, stop_probability 0-0.15. Fewer pillars per side when they would stand closer than
    MIN_GAP; none within 1.5 m of an entrance. Total arrival rate 0.048 ped/(m s) x size x density.
junction
    Corridors of width ``arm_width`` meeting at a square: 3 arms (a T, the missing arm drawn at
    random) or 4 (a crossroads); flows between every pair of arms, ``turn_share`` of the arrivals
    turning. arms 3-4, arm_width [m] 2.5-8, arm_length [m] 8-20, turn_share 0-1.
    Arrivals per arm 0.05 ped/(m s) x arm_width x density.

sidewalk
    A sidewalk along a facade with ``shops`` entrances: people walk by both ways; ``shop_share`` of
    the arrivals walk into or out of a shop (a door region on the facade, a source or a sink);
    passers-by stop at shop windows between the doors with ``window_probability``; benches, bins and
    trees along the curb. length [m] 25-60, width [m] 3-7, shops 2-6, shop_share 0.1-0.4,
    window_probability 0.05-0.3, furniture (count) 0-6. Total arrival rate 0.1 ped/(m s) x width x
    density. Behaviour: wall_preference sampled in [-0.2, 0.8] (facade walkers), speed_contrast in
    [0, 0.3] (walkers and shoppers differ).
forecourt
    A building forecourt: a crowd streams out of the entrance in bursts (``burst_share`` of every
    ``burst_period``, a lecture or show ending) towards the south, west and east edges, while others
    walk in steadily; facade walls beside the door, planters on the forecourt. width [m] 18-40,
    depth [m] 12-25, door_width [m] 2-6, burst_period [s] 60-180, burst_share 0.2-0.8, planters 0-6.
    Mean rate 0.1 ped/(m s) x door width x density out, 0.6 of that in.
plaza_groups
    A busy square where groups stand and talk at ``clusters`` spots (attractors with long dwells)
    while ``through_flows`` flows cut across; sometimes a fountain. size [m] 15-35, clusters 3-8,
    talk_probability 0.15-0.5, talk_time [s] 30-120, through_flows 2-4. Total arrival rate
    0.06 ped/(m s) x size x density. Behaviour: group_share sampled in [0.25, 0.6].
transit_stop
    A tram or bus stop on a sidewalk: passers-by walk along; ``boarding_share`` of the arrivals wait
    on the platform (an attractor released every ``headway``: they board together through the
    doors region at the curb) while alighting passengers stream from the doors for 12 s after each
    arrival (a scheduled flow). length [m] 25-50, width [m] 4-8, headway [s] 60-240, boarding_share
    0.2-0.6, platform_length [m] 8-18, shelter 0-1. Total arrival rate 0.1 ped/(m s) x width x density.
gate_line
    A line of ``gates`` ticket gates across a hall: people walk through one gate each (a waypoint),
    stand ``check_time`` in it (an attractor) and walk on, queueing behind it when busy;
    ``exit_gates`` serve the other direction. width [m] 12-30, depth [m] 12-22, gates 3-8,
    gate_width [m] 0.7-1.0, check_time [s] 1-4, exit_gates 1-3. Arrivals per entry gate
    0.5 / (check_time + 1.5) ped/s x density (about a third of its capacity), half that per exit gate.

Behaviour, shared by every family (:data:`BEHAVIOUR_PARAMS`, drawn by :func:`sample_scene` from a
generator of their own; the defaults are the simulator's original behaviour, the ranges follow):
speed_mean [m/s] 0.85-1.65 and speed_std 0.1-0.3 of the preferred speed; speed_contrast 0-0.3 (flows
alternately faster and slower); group_share 0-0.4 and group_formation (cluster, abreast or file),
group_cohesion 0.5-2; linger_share 0-0.25 with linger_time_mean [s] 5-40; wander_radius [m] 0-1;
hesitation_rate [1/s] 0-0.04; side_preference -1 (keep left) to +1 (keep right); wall_preference
-0.6 to 0.8; corner_cutting 0-1 (see :class:`testbed.scene.Behaviour`). Families override some
ranges (noted above). Any of them can be fixed in a spec, e.g. ``procedural:corridor?linger_share=0.2``.

Attractor regions (notice board, spot, kiosk, windows, talk spots, platform) are sized from Little's law so that the people expected
to stand there average at most 0.5 ped/m^2 at density 1.5; the layout does not depend on density.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable
from urllib.parse import urlencode

import numpy as np
import shapely

from testbed.scene import Rectangle, Scene, SceneError
from testbed.scene import parse_scene

__all__ = [
    "MIN_GAP",
    "Param",
    "Family",
    "FAMILIES",
    "sample_scene",
    "corridor",
    "bottleneck",
    "obstacle_field",
    "crossing",
    "junction",
    "sidewalk",
    "forecourt",
    "plaza_groups",
    "transit_stop",
    "gate_line",
    "BEHAVIOUR_PARAMS",
]

MIN_GAP = 1.4
"""Least clearance between two generated obstacles, or an obstacle and a wall [m]: two people walking
opposite ways pass each other (narrower gaps jam head-on streams in the simulator)."""

_EDGE = 1.5
"""Depth of entrance/exit strips along the bounds [m]."""

_SPECIFIC_FLOW = 1.5
"""Bottleneck capacity used to size arrival rates [ped/(m s)] (measured: about 1.5-1.9)."""


# ---------------------------------------------------------------------------------------------
# Registry


@dataclass(frozen=True)
class Param:
    """One parameter of a family: its default, the range :func:`sample_scene` draws it from
    (``low``..``high``, uniform; integers inclusive) and the wider range ``limits`` accepted when it
    is given explicitly (default: the sampling range). ``choices`` (strings) makes it categorical;
    categorical parameters are not drawn (``sample_scene`` uses the default unless told)."""

    default: Any
    low: float | None = None
    high: float | None = None
    doc: str = ""
    integer: bool = False
    limits: tuple[float, float] | None = None
    choices: tuple[str, ...] = ()
    draw_choice: bool = False
    """Categorical parameters are drawn uniformly among ``choices`` when this is set."""

    def sample(self, rng: np.random.Generator) -> Any:
        if self.choices:
            return self.choices[int(rng.integers(len(self.choices)))] if self.draw_choice else self.default
        if self.integer:
            return int(rng.integers(int(self.low), int(self.high) + 1))
        return round(float(rng.uniform(self.low, self.high)), 3)

    def check(self, family: str, name: str, value: Any) -> Any:
        """``value`` converted to the parameter's type; SceneError when it does not fit."""
        where = f"procedural:{family}"
        if self.choices:
            if value not in self.choices:
                raise SceneError(where, name, f"must be one of {', '.join(self.choices)}, got {value!r}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SceneError(where, name, f"expected a finite number, got {value!r}")
        if self.integer:
            if int(value) != value:
                raise SceneError(where, name, f"expected an integer, got {value!r}")
            value = int(value)
        else:
            value = float(value)
        lo, hi = self.limits or (self.low, self.high)
        if not lo <= value <= hi:
            raise SceneError(where, name, f"must lie in [{lo:g}, {hi:g}], got {value:g}")
        return value


_DENSITY = Param(1.0, 0.5, 1.5, "multiplier of all arrival rates", limits=(0.0, 5.0))

BEHAVIOUR_PARAMS: dict[str, Param] = {
    "speed_mean": Param(1.34, 0.85, 1.65, "mean preferred speed [m/s]", limits=(0.5, 2.0)),
    "speed_std": Param(0.26, 0.1, 0.3, "spread of preferred speeds [m/s]", limits=(0.0, 0.6)),
    "speed_contrast": Param(0.0, 0.0, 0.3, "flows alternately this much faster / slower (commuters, "
                            "visitors): speed_scale 1 +- contrast", limits=(0.0, 0.6)),
    "group_share": Param(0.1, 0.0, 0.4, "share of arrivals that are groups", limits=(0.0, 1.0)),
    "group_formation": Param("cluster", doc="how groups walk", choices=("cluster", "abreast", "file"),
                             draw_choice=True),
    "group_cohesion": Param(1.0, 0.5, 2.0, "multiplier of the group cohesion gain", limits=(0.0, 5.0)),
    "linger_share": Param(0.0, 0.0, 0.25, "share of arrivals that stop once on their way"),
    "linger_time_mean": Param(20.0, 5.0, 40.0, "mean linger stop [s]", limits=(1.0, 600.0)),
    "wander_radius": Param(0.0, 0.0, 1.0, "standing people drift within this radius [m]", limits=(0.0, 3.0)),
    "hesitation_rate": Param(0.0, 0.0, 0.04, "brief stop-and-go pauses per second of walking [1/s]",
                             limits=(0.0, 0.2)),
    "side_preference": Param(1.0, -1.0, 1.0, "+1 keep right, -1 keep left, 0 mixed"),
    "wall_preference": Param(0.0, -0.6, 0.8, "> 0 walk along walls, < 0 keep to the centre",
                             limits=(-1.0, 1.0)),
    "corner_cutting": Param(0.0, 0.0, 1.0, "0 routes keep off walls, 1 desire lines cut corners"),
}
"""How people behave, shared by every family (see :class:`testbed.scene.Behaviour`); the defaults
are the simulator's original behaviour. :func:`sample_scene` draws them from a generator of their
own (seeded by the scene's seed), so a family's layout for a seed does not depend on them. A family
may give other defaults or ranges for some of them (its ``behaviour`` overrides)."""

_BEHAVIOUR_TABLE = ("group_formation", "group_cohesion", "linger_share", "linger_time_mean", "wander_radius",
                    "hesitation_rate", "side_preference", "wall_preference", "corner_cutting")
"""Behaviour parameters that go into the scene's ``[behaviour]`` table as they are."""


def _apply_behaviour(data: dict, values: dict) -> None:
    """Write the behaviour parameters in ``values`` into the TOML-shaped scene ``data``."""
    behaviour = {k: values[k] for k in _BEHAVIOUR_TABLE}
    behaviour["linger_time_std"] = _r(values["linger_time_mean"] / 2)
    data["behaviour"] = {**behaviour, **data.get("behaviour", {})}
    ped = data.setdefault("pedestrians", {})
    ped.setdefault("speed_mean", values["speed_mean"])
    ped.setdefault("speed_std", values["speed_std"])
    ped.setdefault("speed_min", min(0.5, values["speed_mean"]))
    for k, flow in enumerate(data.get("flows", [])):
        flow.setdefault("group_share", values["group_share"])
        if values["speed_contrast"] > 0:
            flow.setdefault("speed_scale", _r(1.0 + values["speed_contrast"] * (1 if k % 2 == 0 else -1)))


@dataclass(frozen=True)
class Family:
    """A layout family: ``family(rng_or_seed, **params) -> Scene``; ``params`` documents each knob."""

    name: str
    build: Callable[..., dict]
    params: dict[str, Param] = field(default_factory=dict)
    doc: str = ""
    behaviour: dict[str, Param] = field(default_factory=dict)
    """The behaviour parameters (:data:`BEHAVIOUR_PARAMS` with this family's overrides)."""

    @property
    def all_params(self) -> dict[str, Param]:
        """Layout then behaviour parameters."""
        return {**self.params, **self.behaviour}

    def __call__(self, rng_or_seed: np.random.Generator | int = 0, **params) -> Scene:
        """The scene with ``params`` (defaults for the rest). With an integer seed it equals
        ``sample_scene(name, seed, **all_values)``, so its ``source`` spec rebuilds it; with a
        Generator the layout draws come from it and ``source`` carries no seed."""
        values = self.resolve(params)
        if isinstance(rng_or_seed, np.random.Generator):
            return self._make(rng_or_seed, values, None)
        return sample_scene(self.name, rng_or_seed, **values)

    def resolve(self, params: dict) -> dict:
        """Defaults filled in and every value checked; unknown names raise SceneError."""
        known = self.all_params
        for name in params:
            if name not in known:
                raise SceneError(
                    f"procedural:{self.name}", name,
                    f"unknown parameter; valid: {', '.join(known)}",
                )
        return {n: p.check(self.name, n, params.get(n, p.default)) for n, p in known.items()}

    def _make(self, rng: np.random.Generator, values: dict, seed: int | None) -> Scene:
        spec = f"procedural:{self.name}?" + urlencode({**values, **({} if seed is None else {"seed": seed})})
        data = self.build(rng, **{n: values[n] for n in self.params})
        _apply_behaviour(data, values)
        data.setdefault("name", f"{self.name}" + ("" if seed is None else f"_{seed}"))
        data.setdefault("description", f"procedural {self.name}: " + ", ".join(f"{k}={values[k]}" for k in self.params))
        return parse_scene(data, source=spec)


FAMILIES: dict[str, Family] = {}
"""Family name -> :class:`Family`."""


def _family(params: dict[str, Param], behaviour: dict[str, Param] | None = None):
    def register(build: Callable[..., dict]) -> Family:
        fam = Family(build.__name__, build, {**params, "density": _DENSITY}, (build.__doc__ or "").strip(),
                     {**BEHAVIOUR_PARAMS, **(behaviour or {})})
        FAMILIES[fam.name] = fam
        return fam

    return register


def sample_scene(family: str, seed: int, **overrides) -> Scene:
    """A scene of ``family`` with every parameter not in ``overrides`` drawn from its range.

    One ``np.random.default_rng(seed)`` draws the layout parameters (in the family's parameter
    order) and then the layout; a second generator, ``default_rng([seed, 1, crc32(family)])``, draws the behaviour
    parameters. So ``(family, seed, overrides)`` names exactly one scene, and the layout of a seed
    is the same whatever its behaviour.
    """
    if family not in FAMILIES:
        raise SceneError("procedural", "family", f"unknown family {family!r}; known: {', '.join(FAMILIES)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SceneError(f"procedural:{family}", "seed", f"expected an integer >= 0, got {seed!r}")
    fam = FAMILIES[family]
    fam.resolve(overrides)  # reject unknown names before drawing
    rng = np.random.default_rng(seed)
    drawn = {name: p.sample(rng) for name, p in fam.params.items()}  # always draw all: stable streams
    rng_behaviour = np.random.default_rng([seed, 1, zlib.crc32(family.encode())])
    drawn.update({name: p.sample(rng_behaviour) for name, p in fam.behaviour.items()})
    values = fam.resolve({**drawn, **overrides})
    return fam._make(rng, values, seed)


# ---------------------------------------------------------------------------------------------
# Small builders of TOML-shaped tables


def _r(x: float) -> float:
    return round(float(x), 3)


def _rect(cx, cy, w, h, angle: float = 0.0) -> dict:
    out = {"type": "rectangle", "center": [_r(cx), _r(cy)], "size": [_r(w), _r(h)]}
    if angle:
        out["angle"] = _r(angle)
    return out


def _circle(cx, cy, radius) -> dict:
    return {"type": "circle", "center": [_r(cx), _r(cy)], "radius": _r(radius)}


def _bounds(xmax: float, ymax: float) -> dict:
    return {"xmin": 0.0, "ymin": 0.0, "xmax": _r(xmax), "ymax": _r(ymax)}


def _flow(name, source, sink, rate, group_share=None, waypoints=(), **extra) -> dict:
    """A flow table; ``group_share`` None takes the scene's sampled behaviour value."""
    out = {"name": name, "source": source, "sink": sink, "rate": _r(rate), **extra}
    if group_share is not None:
        out["group_share"] = group_share
    if waypoints:
        out["waypoints"] = list(waypoints)
    return out


def _geometry(shape: dict):
    kind = shape["type"]
    if kind == "circle":
        return shapely.Point(shape["center"]).buffer(shape["radius"], quad_segs=16)
    if kind == "rectangle":
        return Rectangle(tuple(shape["center"]), tuple(shape["size"]), shape.get("angle", 0.0)).to_shapely()
    return shapely.Polygon(shape["vertices"])


_STANDING_DENSITY = 0.5
"""Density [ped/m^2] that standing people may reach in an attractor region on average; regions
are sized for it (denser waiting spots block the passers-by in the simulator)."""


def _standing_area(nominal_rate: float, probability: float, dwell: float, least: float) -> float:
    """Area [m^2] of an attractor region passed by ``nominal_rate`` [ped/s] (at density 1), of whom
    ``probability`` stop for ``dwell`` [s] on average (Little's law), at least ``least``. Sized for
    the top of the sampled density range, so that density changes the rates and nothing else."""
    return max(least, nominal_rate * _DENSITY.high * probability * dwell / _STANDING_DENSITY)


def _max_population(area: float, total_rate: float) -> int:
    return int(min(1000, max(60, 0.6 * area, 60 * total_rate)))


def _scene_table(xmax: float, ymax: float, obstacles: list, regions: dict, flows: list, attractors: list,
                 *, rate: float, initial_per_m2: float) -> dict:
    """The TOML-shaped table of a rectangular layout [0, xmax] x [0, ymax] [m]: the population cap
    sized from its area and total arrival ``rate`` [ped/s], ``initial_per_m2`` people placed at t=0."""
    area = xmax * ymax
    return {"bounds": _bounds(xmax, ymax), "obstacles": obstacles, "regions": regions, "flows": flows,
            "attractors": attractors,
            "sim": {"max_population": _max_population(area, rate), "initial_population": int(initial_per_m2 * area)}}


# ---------------------------------------------------------------------------------------------
# Families


@_family({
    "length": Param(30.0, 15.0, 50.0, "corridor length [m]", limits=(10.0, 200.0)),
    "width": Param(4.0, 2.5, 8.0, "corridor width [m]", limits=(2.0, 30.0)),
    "bidirectional_share": Param(0.5, 0.0, 0.5, "fraction of arrivals walking westbound", limits=(0.0, 1.0)),
    "side_obstacles": Param(0, 0, 6, "boxes against the side walls (count)", integer=True, limits=(0, 20)),
    "stop_probability": Param(0.05, 0.0, 0.1, "chance a passer-by stops at the notice board", limits=(0.0, 1.0)),
}, {"group_share": Param(0.15, 0.0, 0.4, "share of arrivals that are groups", limits=(0.0, 1.0))})
def corridor(rng, *, length, width, bidirectional_share, side_obstacles, stop_probability, density) -> dict:
    """A straight corridor along x, walked both ways."""
    nominal = 0.12 * width  # [ped/s] at density 1: about 0.1 ped/m^2 at walking speed
    total = density * nominal
    board_x = length / 2
    board_len = min(_standing_area(nominal, stop_probability, 8.0, 1.6) / 0.8, length / 3)  # [m] along the wall
    # taken: x-intervals [m] already used on either wall; boxes on opposite walls never overlap in x,
    # so at least 0.8 x width stays free across the corridor.
    taken = [(board_x - board_len / 2, board_x + board_len / 2)] if stop_probability > 0 else []
    obstacles = []
    for _ in range(side_obstacles):
        for _attempt in range(30):
            size = rng.uniform(0.5, 2.0)
            depth = rng.uniform(0.1, 0.2) * width
            x = rng.uniform(_EDGE + 2.0 + size / 2, length - _EDGE - 2.0 - size / 2)
            north = bool(rng.random() < 0.5)
            lo, hi = x - size / 2 - MIN_GAP, x + size / 2 + MIN_GAP
            if any(lo < b and a < hi for a, b in taken):
                continue
            taken.append((x - size / 2, x + size / 2))
            obstacles.append(_rect(x, width - depth / 2 if north else depth / 2, size, depth))
            break
    regions = {
        "west": _rect(_EDGE / 2 + 0.1, width / 2, _EDGE, width - 0.6),
        "east": _rect(length - _EDGE / 2 - 0.1, width / 2, _EDGE, width - 0.6),
    }
    flows = [_flow("eastbound", "west", "east", total * (1 - bidirectional_share))]
    if bidirectional_share > 0:
        flows.append(_flow("westbound", "east", "west", total * bidirectional_share))
    attractors = []
    if stop_probability > 0:  # people stand in front of a notice board on the north wall
        regions["notice_board"] = _rect(board_x, width - 0.5, board_len, 0.8)
        attractors.append({
            "name": "notice_board", "region": "notice_board", "probability": _r(stop_probability),
            "dwell_mean": 8.0, "dwell_std": 3.0,
        })
    return _scene_table(length, width, obstacles, regions, flows, attractors,
                        rate=total, initial_per_m2=0.05)


@_family({
    "room_width": Param(10.0, 8.0, 20.0, "room extent along the door wall [m]", limits=(3.0, 60.0)),
    "room_depth": Param(10.0, 6.0, 15.0, "room extent away from the door wall [m]", limits=(4.0, 60.0)),
    "door_width": Param(1.0, 0.8, 1.6, "clear width of each door [m]", limits=(0.7, 10.0)),
    "door_count": Param(1, 1, 3, "doors in the wall", integer=True, limits=(1, 10)),
    "initial_density": Param(0.5, 0.0, 1.0, "people in the room at t=0 [ped/m^2]", limits=(0.0, 2.0)),
}, {"group_share": Param(0.0, 0.0, 0.2, "share of arrivals that are groups", limits=(0.0, 1.0))})
def bottleneck(rng, *, room_width, room_depth, door_width, door_count, initial_density, density) -> dict:
    """A room emptying through doors in its east wall into a hall."""
    spacing = room_width / (door_count + 1)
    if spacing - door_width < 0.4 or door_width < 0.7:
        raise SceneError(
            "procedural:bottleneck", "door_width",
            f"{door_count} doors of {door_width:g} m do not fit a {room_width:g} m wall (keep 0.4 m between)",
        )
    hall, wall = 6.0, 0.2
    obstacles, y = [], 0.0
    for k in range(door_count):
        centre = spacing * (k + 1)
        lo = centre - door_width / 2
        obstacles.append(_rect(room_depth, (y + lo) / 2, wall, lo - y))
        y = centre + door_width / 2
    obstacles.append(_rect(room_depth, (y + room_width) / 2, wall, room_width - y))
    rate = density * 0.5 * _SPECIFIC_FLOW * door_width * door_count
    room_area = room_depth * room_width
    initial = int(initial_density * room_area * 0.7)  # the spawn region is about 70% of the room
    return {
        "bounds": _bounds(room_depth + hall, room_width),
        "obstacles": obstacles,
        "regions": {
            "room": _rect((room_depth - 1.0) / 2, room_width / 2, room_depth - 2.0, room_width - 1.0),
            "exit": _rect(room_depth + hall - _EDGE / 2 - 0.1, room_width / 2, _EDGE, room_width - 1.0),
        },
        "flows": [_flow("evacuation", "room", "exit", rate)],
        "sim": {"max_population": max(_max_population(room_area, rate), initial + 20), "initial_population": initial},
    }


def _random_obstacle(rng: np.random.Generator, kind: str, centre: tuple[float, float], s: float) -> dict:
    cx, cy = centre
    if kind == "circle":
        return _circle(cx, cy, s / 2)
    if kind == "rectangle":
        return _rect(cx, cy, s, s * rng.uniform(0.3, 1.0), rng.uniform(0.0, 180.0))
    n = int(rng.integers(3, 8))
    angles = 2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n  # increasing: star-shaped
    radii = s / 2 * rng.uniform(0.6, 1.0, n)
    return {"type": "polygon", "vertices": [[_r(cx + r * math.cos(a)), _r(cy + r * math.sin(a))] for r, a in zip(radii, angles)]}


@_family({
    "width": Param(30.0, 20.0, 40.0, "yard extent along x [m]", limits=(10.0, 200.0)),
    "height": Param(20.0, 15.0, 30.0, "yard extent along y [m]", limits=(10.0, 200.0)),
    "obstacle_count": Param(20, 5, 40, "obstacles asked for (fewer when crowded)", integer=True, limits=(0, 500)),
    "size_min": Param(0.6, 0.4, 1.0, "smallest obstacle size [m]", limits=(0.1, 10.0)),
    "size_max": Param(2.0, 1.0, 3.0, "largest obstacle size [m]", limits=(0.1, 10.0)),
    "shapes": Param("mixed", doc="obstacle shapes", choices=("mixed", "circle", "rectangle", "polygon")),
    "stop_probability": Param(0.0, 0.0, 0.1, "chance a passer-by stops at a spot in the yard", limits=(0.0, 1.0)),
})
def obstacle_field(rng, *, width, height, obstacle_count, size_min, size_max, shapes, stop_probability, density) -> dict:
    """A cluttered yard crossed east-west and north-south."""
    if size_min > size_max:
        raise SceneError("procedural:obstacle_field", "size_min", f"must be <= size_max ({size_max:g}), got {size_min:g}")
    kinds = ("circle", "rectangle", "polygon") if shapes == "mixed" else (shapes,)
    clear = shapely.box(_EDGE + MIN_GAP, _EDGE + MIN_GAP, width - _EDGE - MIN_GAP, height - _EDGE - MIN_GAP)
    nominal = 0.02 * (width + height)  # [ped/s] at density 1
    total = density * nominal
    spot = (width * rng.uniform(0.3, 0.7), height * rng.uniform(0.3, 0.7))
    spot_radius = math.sqrt(_standing_area(nominal, stop_probability, 15.0, math.pi) / math.pi)
    keep_free = [shapely.Point(spot).buffer(spot_radius + MIN_GAP)] if stop_probability > 0 else []
    obstacles, placed = [], []
    for _ in range(obstacle_count * 30):
        if len(obstacles) == obstacle_count:
            break
        kind = kinds[len(obstacles) % len(kinds)]
        s = rng.uniform(size_min, size_max)
        centre = (rng.uniform(0, width), rng.uniform(0, height))
        shape = _random_obstacle(rng, kind, centre, s)
        geom = _geometry(shape)
        if not clear.contains(geom) or any(geom.distance(g) < MIN_GAP for g in placed + keep_free):
            continue
        obstacles.append(shape)
        placed.append(geom)
    regions = {
        "west": _rect(_EDGE / 2 + 0.1, height / 2, _EDGE, height * 0.6),
        "east": _rect(width - _EDGE / 2 - 0.1, height / 2, _EDGE, height * 0.6),
        "south": _rect(width / 2, _EDGE / 2 + 0.1, width * 0.4, _EDGE),
        "north": _rect(width / 2, height - _EDGE / 2 - 0.1, width * 0.4, _EDGE),
    }
    w_share = width / (width + height)
    flows = [
        _flow("eastbound", "west", "east", total * w_share / 2),
        _flow("westbound", "east", "west", total * w_share / 2),
        _flow("northbound", "south", "north", total * (1 - w_share) / 2),
        _flow("southbound", "north", "south", total * (1 - w_share) / 2),
    ]
    attractors = []
    if stop_probability > 0:
        regions["spot"] = _circle(spot[0], spot[1], spot_radius)
        attractors.append({"name": "spot", "region": "spot", "probability": _r(stop_probability), "dwell_mean": 15.0, "dwell_std": 5.0})
    return {
        "description": f"procedural obstacle_field: {len(obstacles)} {shapes} obstacles in {width:g} x {height:g} m",
        "bounds": _bounds(width, height),
        "obstacles": obstacles,
        "regions": regions,
        "flows": flows,
        "attractors": attractors,
        "sim": {"max_population": _max_population(width * height, total), "initial_population": int(0.03 * width * height)},
    }


def _edge_region(size: float, angle: float, length: float = 4.0) -> tuple[dict, tuple[float, float]]:
    """An entrance strip on the edge of the square [0, size]^2 where the ray from the centre at
    ``angle`` [rad] leaves it; returns the region and its centre."""
    c = size / 2
    dx, dy = math.cos(angle), math.sin(angle)
    t = c / max(abs(dx), abs(dy))
    x, y = c + t * dx, c + t * dy
    half = length / 2
    inset = _EDGE / 2 + 0.1
    if abs(dx) >= abs(dy):  # east or west edge
        y = min(max(y, half + 0.3), size - half - 0.3)
        x = size - inset if dx > 0 else inset
        return _rect(x, y, _EDGE, length), (x, y)
    x = min(max(x, half + 0.3), size - half - 0.3)
    y = size - inset if dy > 0 else inset
    return _rect(x, y, length, _EDGE), (x, y)


@_family({
    "size": Param(25.0, 15.0, 40.0, "plaza side [m]", limits=(10.0, 200.0)),
    "flow_count": Param(4, 2, 6, "crossing flows", integer=True, limits=(1, 12)),
    "pillar_grid": Param(0, 0, 5, "pillars per side of a square grid (0 = none)", integer=True, limits=(0, 20)),
    "pillar_radius": Param(0.4, 0.2, 0.6, "pillar radius [m]", limits=(0.1, 2.0)),
    "stop_probability": Param(0.08, 0.0, 0.15, "chance a passer-by stops at the kiosk", limits=(0.0, 1.0)),
}, {"group_share": Param(0.15, 0.0, 0.4, "share of arrivals that are groups", limits=(0.0, 1.0))})
def crossing(rng, *, size, flow_count, pillar_grid, pillar_radius, stop_probability, density) -> dict:
    """A square plaza crossed by flows whose axes are spread over 180 degrees."""
    regions, flows = {}, []
    theta0 = rng.uniform(0, 2 * math.pi)
    nominal = 0.048 * size  # [ped/s] in all at density 1
    rate = density * nominal / flow_count
    for k in range(flow_count):
        # Directions spread over half the compass so that flows cross; each walked either way.
        angle = theta0 + math.pi * (k + rng.uniform(-0.25, 0.25)) / flow_count
        angle += math.pi * float(rng.random() < 0.5)
        src, _ = _edge_region(size, angle + math.pi)
        dst, _ = _edge_region(size, angle + rng.uniform(-0.4, 0.4))
        regions[f"in_{k}"], regions[f"out_{k}"] = src, dst
        flows.append(_flow(f"flow_{k}", f"in_{k}", f"out_{k}", rate))
    region_geoms = [_geometry(r).buffer(1.5) for r in regions.values()]
    kiosk = (size * rng.uniform(0.25, 0.75), size * rng.uniform(0.25, 0.75))
    kiosk_radius = math.sqrt(_standing_area(nominal, stop_probability, 20.0, 1.2**2 * math.pi) / math.pi)
    if stop_probability > 0:
        region_geoms.append(shapely.Point(kiosk).buffer(kiosk_radius + MIN_GAP))
    obstacles = []
    # Fewer pillars per side when the grid would leave less than MIN_GAP between them.
    grid = min(pillar_grid, int(size / (2 * pillar_radius + MIN_GAP)) - 1)
    if grid > 0:
        step = size / (grid + 1)
        for i in range(grid):
            for j in range(grid):
                p = _circle(step * (i + 1), step * (j + 1), pillar_radius)
                if not any(g.intersects(_geometry(p)) for g in region_geoms):
                    obstacles.append(p)
    attractors = []
    if stop_probability > 0:
        regions["kiosk"] = _circle(kiosk[0], kiosk[1], kiosk_radius)
        attractors.append({"name": "kiosk", "region": "kiosk", "probability": _r(stop_probability), "dwell_mean": 20.0, "dwell_std": 8.0})
    return _scene_table(size, size, obstacles, regions, flows, attractors,
                        rate=rate * flow_count, initial_per_m2=0.03)


_ARMS = ("east", "north", "west", "south")


@_family({
    "arms": Param(4, 3, 4, "corridors meeting (3: a T, 4: a crossroads)", integer=True),
    "arm_width": Param(4.0, 2.5, 8.0, "corridor width [m]", limits=(2.0, 30.0)),
    "arm_length": Param(12.0, 8.0, 20.0, "corridor length from the junction square [m]", limits=(5.0, 100.0)),
    "turn_share": Param(0.4, 0.0, 1.0, "fraction of arrivals turning instead of going straight"),
})
def junction(rng, *, arms, arm_width, arm_length, turn_share, density) -> dict:
    """Corridors meeting at a square: a T or a crossroads."""
    L, w = arm_length, arm_width
    side = 2 * L + w
    hi = L + w  # the junction square spans [L, hi] on both axes
    present = list(_ARMS)
    if arms == 3:
        present.remove(_ARMS[int(rng.integers(4))])
    obstacles = [  # four corner blocks
        _rect(L / 2, L / 2, L, L), _rect(hi + L / 2, L / 2, L, L),
        _rect(L / 2, hi + L / 2, L, L), _rect(hi + L / 2, hi + L / 2, L, L),
    ]
    closed = {"east": (hi + L / 2, side / 2, L, w), "west": (L / 2, side / 2, L, w),
              "north": (side / 2, hi + L / 2, w, L), "south": (side / 2, L / 2, w, L)}
    obstacles += [_rect(*closed[a]) for a in _ARMS if a not in present]
    inset, length = _EDGE / 2 + 0.1, w - 0.6
    where = {"east": (side - inset, side / 2, _EDGE, length), "west": (inset, side / 2, _EDGE, length),
             "north": (side / 2, side - inset, length, _EDGE), "south": (side / 2, inset, length, _EDGE)}
    regions = {a: _rect(*where[a]) for a in present}
    per_arm = density * 0.05 * w  # [ped/s] leaving each arm
    flows = []
    for a in present:
        opposite = _ARMS[(_ARMS.index(a) + 2) % 4]
        targets = [b for b in present if b != a]
        turns = [b for b in targets if b != opposite]
        straight_share = 0.0 if opposite not in present else 1.0 - turn_share
        turn_share_here = 1.0 - straight_share
        for b in targets:
            share = straight_share if b == opposite else turn_share_here / len(turns)
            if share > 0:
                flows.append(_flow(f"{a}_to_{b}", a, b, per_arm * share))
    total = per_arm * len(present)
    area = side * w * 2 - w * w
    return {
        "bounds": _bounds(side, side),
        "obstacles": obstacles,
        "regions": regions,
        "flows": flows,
        "sim": {"max_population": _max_population(area, total), "initial_population": int(0.05 * area)},
    }


# ---------------------------------------------------------------------------------------------
# Places where people are recorded: street fronts, forecourts, plazas, stops, gate lines


@_family({
    "length": Param(40.0, 25.0, 60.0, "sidewalk length [m]", limits=(12.0, 200.0)),
    "width": Param(4.5, 3.0, 7.0, "sidewalk width, facade to curb [m]", limits=(2.5, 20.0)),
    "shops": Param(4, 2, 6, "shop entrances along the facade", integer=True, limits=(1, 20)),
    "shop_share": Param(0.25, 0.1, 0.4, "share of passers-by who enter or leave a shop", limits=(0.0, 1.0)),
    "window_probability": Param(0.15, 0.05, 0.3, "chance a passer-by stops at a shop window",
                                limits=(0.0, 1.0)),
    "furniture": Param(3, 0, 6, "benches, bins and trees along the curb (count)", integer=True,
                       limits=(0, 30)),
}, {"wall_preference": Param(0.3, -0.2, 0.8, "> 0 walk along walls, < 0 keep to the centre", limits=(-1.0, 1.0)),
    "speed_contrast": Param(0.15, 0.0, 0.3, "walkers faster, shoppers slower: speed_scale 1 +- contrast",
                            limits=(0.0, 0.6))})
def sidewalk(rng, *, length, width, shops, shop_share, window_probability, furniture, density) -> dict:
    """A sidewalk along shop fronts: people walk by, enter and leave shops, stop at windows.

    The street scenes of public recordings."""
    nominal = 0.1 * width  # [ped/s] along the sidewalk at density 1
    total = density * nominal
    # Facade along the north edge: shop doors are regions on it, shop windows between the doors.
    spacing = (length - 2 * _EDGE - 4.0) / shops
    doors = [_EDGE + 2.0 + spacing * (k + 0.5) + rng.uniform(-0.2, 0.2) * spacing for k in range(shops)]
    regions = {
        "west": _rect(_EDGE / 2 + 0.1, width / 2, _EDGE, width - 0.6),
        "east": _rect(length - _EDGE / 2 - 0.1, width / 2, _EDGE, width - 0.6),
    }
    flows = [_flow("walk_east", "west", "east", total * (1 - shop_share) / 2),
             _flow("walk_west", "east", "west", total * (1 - shop_share) / 2)]
    per_shop = total * shop_share / (2 * shops)
    attractors = []
    window_len = min(spacing - 2.0, 4.0)
    for k, x in enumerate(doors):
        regions[f"shop_{k}"] = _rect(x, width - 0.45, 1.6, 0.7)
        end = "west" if k % 2 else "east"
        flows.append(_flow(f"enter_{k}", "west" if end == "east" else "east", f"shop_{k}", per_shop))
        flows.append(_flow(f"leave_{k}", f"shop_{k}", end, per_shop))
        if window_probability > 0 and window_len > 0.8:
            wx = x + spacing / 2
            if wx + window_len / 2 < length - _EDGE - 0.5:
                depth = min(1.0, max(0.6, _standing_area(nominal, window_probability / shops, 10.0, 0.6) / window_len))
                regions[f"window_{k}"] = _rect(wx, width - depth / 2 - 0.15, window_len, depth)
                attractors.append({"name": f"window_{k}", "region": f"window_{k}",
                                   "probability": _r(window_probability / max(1, shops // 2)),
                                   "dwell_mean": 10.0, "dwell_std": 5.0,
                                   "flows": ["walk_east", "walk_west"]})
    obstacles = []
    taken = []
    for _ in range(furniture):
        for _attempt in range(30):
            x = rng.uniform(_EDGE + 2.0, length - _EDGE - 2.0)
            if any(abs(x - t) < 2.5 for t in taken):
                continue
            taken.append(x)
            if rng.random() < 0.5:
                obstacles.append(_circle(x, 0.45, rng.uniform(0.25, 0.4)))  # a tree or bin
            else:
                obstacles.append(_rect(x, 0.4, rng.uniform(1.2, 2.0), 0.5))  # a bench
            break
    return _scene_table(length, width, obstacles, regions, flows, attractors,
                        rate=total, initial_per_m2=0.04)


@_family({
    "width": Param(28.0, 18.0, 40.0, "forecourt extent along the building [m]", limits=(10.0, 200.0)),
    "depth": Param(18.0, 12.0, 25.0, "forecourt depth from the building [m]", limits=(8.0, 200.0)),
    "door_width": Param(3.0, 2.0, 6.0, "building entrance width [m]", limits=(1.0, 20.0)),
    "burst_period": Param(120.0, 60.0, 180.0, "time between crowds leaving the building [s]",
                          limits=(20.0, 3600.0)),
    "burst_share": Param(0.5, 0.2, 0.8, "fraction of a period during which the crowd streams out",
                         limits=(0.05, 1.0)),
    "planters": Param(2, 0, 6, "planters or pillars on the forecourt (count)", integer=True, limits=(0, 30)),
})
def forecourt(rng, *, width, depth, door_width, burst_period, burst_share, planters, density) -> dict:
    """A building forecourt: crowds stream out of the entrance in bursts, others walk in.

    A lecture or a show ending; people go to and come from the forecourt's edges."""
    door_x = width * rng.uniform(0.35, 0.65)
    nominal = 0.1 * door_width  # [ped/s] in each direction at density 1
    total = density * nominal
    regions = {
        "door": _rect(door_x, depth - _EDGE / 2 - 0.1, door_width, _EDGE),
        "south": _rect(width / 2, _EDGE / 2 + 0.1, width * 0.5, _EDGE),
        "west": _rect(_EDGE / 2 + 0.1, depth * 0.4, _EDGE, depth * 0.4),
        "east": _rect(width - _EDGE / 2 - 0.1, depth * 0.4, _EDGE, depth * 0.4),
    }
    # The facade: walls either side of the door along the north edge, 1.5 m deep steps in front.
    obstacles = []
    if door_x - door_width / 2 > 0.5:
        obstacles.append(_rect((door_x - door_width / 2) / 2, depth - 0.5, door_x - door_width / 2, 1.0))
    if width - door_x - door_width / 2 > 0.5:
        obstacles.append(_rect((width + door_x + door_width / 2) / 2, depth - 0.5, width - door_x - door_width / 2, 1.0))
    open_s = _r(burst_period * burst_share)
    flows = []
    shares = {"south": 0.5, "west": 0.25, "east": 0.25}
    for edge, share in shares.items():
        flows.append(_flow(f"out_{edge}", "door", edge, total * share,
                           schedule_period=_r(burst_period), schedule_open=open_s))
        flows.append(_flow(f"in_{edge}", edge, "door", total * share * 0.6))
    keep_free = [_geometry(r).buffer(MIN_GAP) for r in regions.values()]
    placed = []
    for _ in range(planters * 30):
        if len(placed) >= planters:
            break
        centre = (rng.uniform(3.0, width - 3.0), rng.uniform(3.0, depth - 4.0))
        shape = _circle(*centre, rng.uniform(0.4, 1.0)) if rng.random() < 0.5 else \
            _rect(*centre, rng.uniform(1.0, 3.0), rng.uniform(1.0, 2.0))
        geom = _geometry(shape)
        if any(geom.distance(g) < MIN_GAP for g in placed + keep_free):
            continue
        obstacles.append(shape)
        placed.append(geom)
    return {
        "bounds": _bounds(width, depth),
        "obstacles": obstacles,
        "regions": regions,
        "flows": flows,
        "sim": {"max_population": _max_population(width * depth, 2 * total / max(burst_share, 0.05)),
                "initial_population": int(0.02 * width * depth)},
    }


@_family({
    "size": Param(25.0, 15.0, 35.0, "plaza side [m]", limits=(10.0, 200.0)),
    "clusters": Param(5, 3, 8, "spots where groups stand and talk", integer=True, limits=(1, 30)),
    "talk_probability": Param(0.3, 0.15, 0.5, "chance an arrival joins a conversation spot", limits=(0.0, 1.0)),
    "talk_time": Param(60.0, 30.0, 120.0, "mean time groups stand and talk [s]", limits=(1.0, 1800.0)),
    "through_flows": Param(3, 2, 4, "flows cutting across the plaza", integer=True, limits=(1, 12)),
}, {"group_share": Param(0.4, 0.25, 0.6, "share of arrivals that are groups", limits=(0.0, 1.0)),
    "linger_share": Param(0.05, 0.0, 0.2, "share of arrivals that stop once on their way")})
def plaza_groups(rng, *, size, clusters, talk_probability, talk_time, through_flows, density) -> dict:
    """A busy square where groups stand and talk in clusters while others cut through."""
    regions, flows = {}, []
    theta0 = rng.uniform(0, 2 * math.pi)
    nominal = 0.06 * size  # [ped/s] in all at density 1
    rate = density * nominal / through_flows
    for k in range(through_flows):
        angle = theta0 + math.pi * (k + rng.uniform(-0.25, 0.25)) / through_flows + math.pi * float(rng.random() < 0.5)
        src, _ = _edge_region(size, angle + math.pi)
        dst, _ = _edge_region(size, angle + rng.uniform(-0.4, 0.4))
        regions[f"in_{k}"], regions[f"out_{k}"] = src, dst
        flows.append(_flow(f"flow_{k}", f"in_{k}", f"out_{k}", rate))
    keep_free = [_geometry(r).buffer(1.5) for r in regions.values()]
    spot_radius = math.sqrt(_standing_area(nominal / clusters, talk_probability, talk_time, 1.5**2 * math.pi)
                            / math.pi)
    spot_radius = min(spot_radius, size / 8)
    attractors, placed = [], []
    for _ in range(clusters * 40):
        if len(placed) == clusters:
            break
        c = (rng.uniform(spot_radius + 2, size - spot_radius - 2), rng.uniform(spot_radius + 2, size - spot_radius - 2))
        geom = shapely.Point(c).buffer(spot_radius)
        if any(geom.distance(g) < 1.5 for g in placed + keep_free):
            continue
        name = f"spot_{len(placed)}"
        regions[name] = _circle(c[0], c[1], spot_radius)
        attractors.append({"name": name, "region": name, "probability": _r(talk_probability / clusters * 2),
                           "dwell_mean": _r(talk_time), "dwell_std": _r(talk_time / 3)})
        placed.append(geom)
    obstacles = []
    if rng.random() < 0.5:  # a fountain or monument in a free place
        for _ in range(30):
            c = (rng.uniform(0.3, 0.7) * size, rng.uniform(0.3, 0.7) * size)
            radius = rng.uniform(1.0, 2.5)
            geom = shapely.Point(c).buffer(radius)
            if not any(geom.distance(g) < MIN_GAP for g in placed + keep_free):
                obstacles.append(_circle(c[0], c[1], radius))
                break
    return _scene_table(size, size, obstacles, regions, flows, attractors,
                        rate=nominal * density * 3, initial_per_m2=0.03)


@_family({
    "length": Param(35.0, 25.0, 50.0, "sidewalk length [m]", limits=(15.0, 200.0)),
    "width": Param(5.0, 4.0, 8.0, "sidewalk width, facade to curb [m]", limits=(3.0, 20.0)),
    "headway": Param(120.0, 60.0, 240.0, "time between trams or buses [s]", limits=(20.0, 3600.0)),
    "boarding_share": Param(0.4, 0.2, 0.6, "share of arrivals who wait for the tram", limits=(0.0, 1.0)),
    "platform_length": Param(12.0, 8.0, 18.0, "length of the stop along the curb [m]", limits=(3.0, 100.0)),
    "shelter": Param(1, 0, 1, "a shelter on the platform (0 or 1)", integer=True),
})
def transit_stop(rng, *, length, width, headway, boarding_share, platform_length, shelter, density) -> dict:
    """A tram or bus stop: people wait, then board together; alighting passengers stream off.

    Passers-by walk along the sidewalk meanwhile."""
    platform_length = min(platform_length, length - 2 * _EDGE - 4.0)
    nominal = 0.1 * width
    total = density * nominal
    cx = length / 2
    regions = {
        "west": _rect(_EDGE / 2 + 0.1, width / 2 + 0.5, _EDGE, width - 1.6),
        "east": _rect(length - _EDGE / 2 - 0.1, width / 2 + 0.5, _EDGE, width - 1.6),
        "doors": _rect(cx, 0.35, platform_length, 0.5),
    }
    waiting = total * boarding_share
    depth = min(width - 2.5, max(1.5, _standing_area(nominal, boarding_share, headway / 2 + 5.0, 1.5)
                                 / platform_length))
    regions["platform"] = _rect(cx, 0.6 + depth / 2 + 0.2, platform_length, depth)
    obstacles = []
    if shelter:
        obstacles.append(_rect(cx + platform_length / 2 + 1.8, 0.9, 2.0, 0.8))
    offset = _r(rng.uniform(10.0, headway))
    flows = [
        _flow("walk_east", "west", "east", total * (1 - boarding_share) / 2),
        _flow("walk_west", "east", "west", total * (1 - boarding_share) / 2),
        _flow("board_from_west", "west", "doors", waiting / 2),
        _flow("board_from_east", "east", "doors", waiting / 2),
        _flow("alight_west", "doors", "west", waiting / 2, schedule_period=_r(headway), schedule_open=12.0,
              schedule_offset=offset),
        _flow("alight_east", "doors", "east", waiting / 2, schedule_period=_r(headway), schedule_open=12.0,
              schedule_offset=offset),
    ]
    attractors = [{"name": "platform", "region": "platform", "probability": 1.0, "dwell_mean": 3.0,
                   "dwell_std": 1.0, "flows": ["board_from_west", "board_from_east"],
                   "release_period": _r(headway), "release_offset": offset}]
    return _scene_table(length, width, obstacles, regions, flows, attractors,
                        rate=total * 3, initial_per_m2=0.03)


@_family({
    "width": Param(20.0, 12.0, 30.0, "hall width along the gate line [m]", limits=(6.0, 200.0)),
    "depth": Param(16.0, 12.0, 22.0, "hall depth across the gate line [m]", limits=(8.0, 200.0)),
    "gates": Param(5, 3, 8, "gates in the line", integer=True, limits=(1, 40)),
    "gate_width": Param(0.8, 0.7, 1.0, "clear width of a gate [m]", limits=(0.6, 3.0)),
    "check_time": Param(2.0, 1.0, 4.0, "mean time to pass a gate (ticket check) [s]", limits=(0.0, 60.0)),
    "exit_gates": Param(1, 1, 3, "gates used in the other direction", integer=True, limits=(0, 40)),
})
def gate_line(rng, *, width, depth, gates, gate_width, check_time, exit_gates, density) -> dict:
    """A line of ticket gates across a hall: people queue, stop briefly in a gate, walk on.

    A station or stadium entrance; a few gates serve the other direction."""
    wall, y = 0.3, depth / 2
    spacing = (width - 4.0) / gates
    if spacing < gate_width + 0.4:
        raise SceneError("procedural:gate_line", "gates", f"{gates} gates of {gate_width:g} m do not fit a "
                         f"{width:g} m hall (keep 0.4 m between)")
    exit_gates = min(exit_gates, gates - 1)
    centres = [2.0 + spacing * (k + 0.5) for k in range(gates)]
    obstacles, x = [], 0.0
    for c in centres:
        lo = c - gate_width / 2
        obstacles.append(_rect((x + lo) / 2, y, lo - x, wall))
        x = c + gate_width / 2
    obstacles.append(_rect((x + width) / 2, y, width - x, wall))
    regions = {
        "south": _rect(width / 2, _EDGE / 2 + 0.1, width * 0.6, _EDGE),
        "north": _rect(width / 2, depth - _EDGE / 2 - 0.1, width * 0.6, _EDGE),
    }
    per_gate = density * 0.5 / (check_time + 1.5)  # [ped/s] per gate: about 1/3 of its capacity at density 1
    exits = set(int(i) for i in rng.choice(gates, exit_gates, replace=False)) if exit_gates else set()
    total = per_gate * (gates - len(exits) + 0.5 * len(exits))
    flows, attractors = [], []
    for k, c in enumerate(centres):
        regions[f"gate_{k}"] = _rect(c, y, gate_width - 0.1, wall + 0.5)
        inbound = k not in exits
        src, dst = ("south", "north") if inbound else ("north", "south")
        share = per_gate if inbound else 0.5 * per_gate
        flows.append(_flow(f"via_gate_{k}", src, dst, share, waypoints=[f"gate_{k}"]))
        if check_time > 0:
            attractors.append({"name": f"check_{k}", "region": f"gate_{k}", "probability": 1.0,
                               "dwell_mean": _r(check_time), "dwell_std": _r(check_time / 3),
                               "flows": [f"via_gate_{k}"]})
    return _scene_table(width, depth, obstacles, regions, flows, attractors,
                        rate=total, initial_per_m2=0.02)
