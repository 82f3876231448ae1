"""Scene model: the layout (bounds, obstacles), where people come from and go to, and who they are.

A scene is plain frozen data, in metres and seconds. It is loaded from TOML by
:func:`load_scene` (validated, with errors naming file, field and reason) or built in code
(the procedural families in :mod:`scenes.procedural`). The simulator only reads it.

Shapes convert to shapely geometry for the checks and rasterisation in :mod:`testbed.geometry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Union

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from testbed.errors import UserError

__all__ = [
    "Bounds",
    "Polygon",
    "Rectangle",
    "Circle",
    "Wall",
    "Obstacle",
    "Region",
    "Flow",
    "Attractor",
    "PedestrianParams",
    "DomainShift",
    "Behaviour",
    "BEHAVIOUR_LIMITS",
    "GROUP_FORMATIONS",
    "PopulationLimits",
    "Scene",
    "SceneError",
]

Point = tuple[float, float]


class SceneError(UserError, ValueError):
    """A scene is invalid. ``str(err)`` reads ``FILE: FIELD: REASON``."""

    def __init__(self, source: str | None, field: str, reason: str):
        self.source = source or "<scene>"
        self.field = field
        self.reason = reason
        super().__init__(f"{self.source}: {field}: {reason}")


@dataclass(frozen=True)
class Bounds:
    """Axis-aligned walkable area [m]; pedestrians never leave it (it is walled in)."""

    xmin: float
    ymin: float
    xmax: float
    ymax: float

    @property
    def width(self) -> float:
        return self.xmax - self.xmin

    @property
    def height(self) -> float:
        return self.ymax - self.ymin

    @property
    def area(self) -> float:
        """[m^2]"""
        return self.width * self.height

    def to_shapely(self) -> BaseGeometry:
        return shapely.box(self.xmin, self.ymin, self.xmax, self.ymax)


@dataclass(frozen=True)
class Polygon:
    """A simple polygon, vertices [m] in order (either winding), not closed."""

    vertices: tuple[Point, ...]

    def to_shapely(self) -> BaseGeometry:
        return shapely.Polygon(self.vertices)


@dataclass(frozen=True)
class Rectangle:
    """A rectangle of ``size`` (width, height) [m] centred at ``center`` [m], rotated ``angle`` [deg]."""

    center: Point
    size: Point
    angle: float = 0.0

    def corners(self) -> tuple[Point, ...]:
        """Four corners [m], counter-clockwise."""
        cx, cy = self.center
        hw, hh = self.size[0] / 2, self.size[1] / 2
        c, s = math.cos(math.radians(self.angle)), math.sin(math.radians(self.angle))
        local = ((-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh))
        return tuple((cx + c * x - s * y, cy + s * x + c * y) for x, y in local)

    def to_shapely(self) -> BaseGeometry:
        return shapely.Polygon(self.corners())


@dataclass(frozen=True)
class Circle:
    """A disc of ``radius`` [m] at ``center`` [m]."""

    center: Point
    radius: float

    def to_shapely(self) -> BaseGeometry:
        return shapely.Point(self.center).buffer(self.radius, quad_segs=16)


@dataclass(frozen=True)
class Wall:
    """A wall segment from ``start`` to ``end`` [m] with ``thickness`` [m] (square caps)."""

    start: Point
    end: Point
    thickness: float = 0.2

    def to_shapely(self) -> BaseGeometry:
        return shapely.LineString([self.start, self.end]).buffer(
            self.thickness / 2, cap_style="square", join_style="mitre"
        )


Obstacle = Union[Polygon, Rectangle, Circle, Wall]
RegionShape = Union[Rectangle, Circle]


@dataclass(frozen=True)
class Region:
    """A named area where people spawn, head to, pass through or pause (rectangle or circle)."""

    name: str
    shape: RegionShape

    def to_shapely(self) -> BaseGeometry:
        return self.shape.to_shapely()

    @property
    def center(self) -> Point:
        return self.shape.center

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Uniform points inside the region, ``(n, 2)`` [m]."""
        if isinstance(self.shape, Circle):
            r = self.shape.radius * np.sqrt(rng.random(n))
            a = rng.random(n) * 2 * np.pi
            return np.asarray(self.shape.center) + np.stack([r * np.cos(a), r * np.sin(a)], -1)
        w, h = self.shape.size
        local = (rng.random((n, 2)) - 0.5) * np.array([w, h])
        c, s = math.cos(math.radians(self.shape.angle)), math.sin(math.radians(self.shape.angle))
        rot = np.array([[c, -s], [s, c]])
        return np.asarray(self.shape.center) + local @ rot.T

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Which of ``points`` ``(n, 2)`` [m] lie inside, ``(n,)`` bool."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if isinstance(self.shape, Circle):
            return np.linalg.norm(points - np.asarray(self.shape.center), axis=1) <= self.shape.radius
        c, s = math.cos(math.radians(self.shape.angle)), math.sin(math.radians(self.shape.angle))
        d = points - np.asarray(self.shape.center)
        local = d @ np.array([[c, -s], [s, c]])  # rotate by -angle
        w, h = self.shape.size
        return (np.abs(local[:, 0]) <= w / 2) & (np.abs(local[:, 1]) <= h / 2)


@dataclass(frozen=True)
class Flow:
    """People arriving at ``source`` as a Poisson process and walking to ``sink``.

    rate: arrivals [ped/s] (a group counts as one arrival of several people).
    waypoints: region names visited in order between source and sink.
    group_share: probability that an arrival is a small group instead of one person.
    group_size: (min, max) people in a group, inclusive.
    speed_scale: multiplies this flow's preferred speeds (commuters > 1, strolling visitors < 1).
    schedule_period, schedule_open, schedule_offset [s]: with a period > 0, people arrive only
        during the first ``schedule_open`` seconds of every period (starting at ``schedule_offset``),
        in bursts at ``rate * period / open`` (the mean rate stays ``rate``): a tram's doors, a
        lecture ending. Period 0 (default): a steady Poisson process.
    """

    name: str
    source: str
    sink: str
    rate: float
    waypoints: tuple[str, ...] = ()
    group_share: float = 0.0
    group_size: tuple[int, int] = (2, 3)
    speed_scale: float = 1.0
    schedule_period: float = 0.0
    schedule_open: float = 0.0
    schedule_offset: float = 0.0

    def arrival_time(self, open_time: float) -> float:
        """Scene time [s] of the arrival at ``open_time`` [s] of accumulated open time (the
        Poisson process runs on open time; the identity when there is no schedule)."""
        if self.schedule_period <= 0:
            return open_time
        cycles = math.floor(open_time / self.schedule_open)
        return self.schedule_offset + cycles * self.schedule_period + (open_time - cycles * self.schedule_open)

    @property
    def burst_factor(self) -> float:
        """How much faster than ``rate`` people arrive while the schedule is open (1 without one)."""
        return self.schedule_period / self.schedule_open if self.schedule_period > 0 else 1.0


@dataclass(frozen=True)
class Attractor:
    """A place where some passers-by stop for a while (a kiosk, a ticket machine).

    region: name of the region where they stand.
    probability: chance that a pedestrian of one of ``flows`` (all flows when empty) stops here.
    dwell_mean, dwell_std: pause duration [s], normal, clipped at 0.
    release_period, release_offset [s]: with a period > 0, people who have stood their dwell
        still wait for the next release time ``offset + k * period`` (a tram arriving, a gate
        opening), so they leave together. Period 0 (default): each leaves after their dwell.
    """

    name: str
    region: str
    probability: float
    dwell_mean: float = 5.0
    dwell_std: float = 2.0
    flows: tuple[str, ...] = ()
    release_period: float = 0.0
    release_offset: float = 0.0


@dataclass(frozen=True)
class PedestrianParams:
    """Distributions of per-person parameters.

    speed: preferred speed [m/s] ~ N(speed_mean, speed_std) clipped to [speed_min, speed_max].
    radius: body radius [m] ~ U(radius_min, radius_max).
    reaction_time: relaxation time of the goal force [s] ~ N(mean, std) clipped to [0.2, 2.0].
    """

    speed_mean: float = 1.34
    speed_std: float = 0.26
    speed_min: float = 0.5
    speed_max: float = 2.2
    radius_min: float = 0.2
    radius_max: float = 0.3
    reaction_time_mean: float = 0.5
    reaction_time_std: float = 0.1


@dataclass(frozen=True)
class DomainShift:
    """Knobs that move a scene away from its nominal domain, for adaptation stress tests.

    speed_scale: multiplies every preferred speed.
    flow_mix: per-flow multipliers of the arrival rate (flows not named keep 1.0).
    sensor_noise: std of Gaussian position noise on observations [m] (applied by the env, not the sim).
    """

    speed_scale: float = 1.0
    flow_mix: tuple[tuple[str, float], ...] = ()
    sensor_noise: float = 0.0

    def rate_multiplier(self, flow_name: str) -> float:
        return dict(self.flow_mix).get(flow_name, 1.0)


GROUP_FORMATIONS = ("cluster", "abreast", "file")
"""How group members arrange themselves: around their centroid, side by side across their walking
direction, or one behind the other."""


@dataclass(frozen=True)
class Behaviour:
    """How the people of a scene behave, beyond their bodies and speeds (the ``[behaviour]`` table).

    Every default reproduces the simulator's original behaviour; ranges are validated on load.

    linger_share: share of arrivals [0, 1] that stop once on their way, at a uniform moment of the
        first leg's expected walking time, and stand there (window-shopping, a phone call).
    linger_time_mean, linger_time_std: duration of such a stop [s], normal clipped at 1 s
        (mean 1-600, std 0-300).
    wander_radius: people standing (lingering or at an attractor) drift between spots within this
        radius [m] of where they stopped, a new spot every about 4 s (0-3; 0: stand still).
    hesitation_rate: rate [1/s] at which a walking person pauses briefly, stop-and-go (0-0.2).
    hesitation_time: mean of that pause [s], exponential (0.2-20).
    side_preference: which side people pass others on, in [-1, 1]: +1 all keep right, -1 all
        keep left, 0 each person's side drawn at random (the share keeping right is (1 + s) / 2).
    wall_preference: in [-1, 1]: > 0 people drift towards the nearest wall or obstacle within 2 m
        (walking along facades), < 0 they keep away from them (centre seeking); the drift is
        ``|wall_preference| * WALL_DRIFT`` [m/s^2].
    corner_cutting: in [0, 1]: 0 routes keep clear of walls and pass through the middle of doors
        (the routing cost); 1 desire lines cut corners as close as bodies allow (no wall cost).
    group_formation: one of :data:`GROUP_FORMATIONS`.
    group_cohesion: multiplier [0, 5] of the group cohesion gain (0: members drift apart).
    """

    linger_share: float = 0.0
    linger_time_mean: float = 20.0
    linger_time_std: float = 10.0
    wander_radius: float = 0.0
    hesitation_rate: float = 0.0
    hesitation_time: float = 2.0
    side_preference: float = 1.0
    wall_preference: float = 0.0
    corner_cutting: float = 0.0
    group_formation: str = "cluster"
    group_cohesion: float = 1.0


BEHAVIOUR_LIMITS: dict[str, tuple[float, float]] = {
    "linger_share": (0.0, 1.0),
    "linger_time_mean": (1.0, 600.0),
    "linger_time_std": (0.0, 300.0),
    "wander_radius": (0.0, 3.0),
    "hesitation_rate": (0.0, 0.2),
    "hesitation_time": (0.2, 20.0),
    "side_preference": (-1.0, 1.0),
    "wall_preference": (-1.0, 1.0),
    "corner_cutting": (0.0, 1.0),
    "group_cohesion": (0.0, 5.0),
}
"""Accepted [low, high] of each numeric :class:`Behaviour` field (units as documented there)."""


@dataclass(frozen=True)
class PopulationLimits:
    """How many people a scene holds (its ``[sim]`` table).

    max_population: cap on pedestrians present at once; arrivals beyond it wait.
    initial_population: pedestrians placed along their routes at t=0, so the scene starts populated.
    """

    max_population: int = 200
    initial_population: int = 0


@dataclass(frozen=True)
class Scene:
    """A complete scene: layout, regions, flows, people and domain knobs. Units: metres, seconds."""

    name: str
    bounds: Bounds
    obstacles: tuple[Obstacle, ...] = ()
    regions: tuple[Region, ...] = ()
    flows: tuple[Flow, ...] = ()
    attractors: tuple[Attractor, ...] = ()
    pedestrians: PedestrianParams = field(default_factory=PedestrianParams)
    domain: DomainShift = field(default_factory=DomainShift)
    behaviour: Behaviour = field(default_factory=Behaviour)
    sim: PopulationLimits = field(default_factory=PopulationLimits)
    description: str = ""
    source: str | None = None
    """Where the scene came from (a file path or a procedural family with its seed)."""

    def region(self, name: str) -> Region:
        for r in self.regions:
            if r.name == name:
                return r
        raise KeyError(name)

    def obstacle_union(self) -> BaseGeometry:
        """All obstacles as one shapely geometry (empty when there are none)."""
        if not self.obstacles:
            return shapely.GeometryCollection()
        return shapely.union_all([o.to_shapely() for o in self.obstacles])
