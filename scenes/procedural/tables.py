"""Small builders of the TOML-shaped tables the families return (rounded coordinates, shapes,
flows, population caps), and the spacing constants every family respects."""

from __future__ import annotations

import math

import shapely

from testbed.scene import Rectangle

__all__ = ["MIN_GAP"]

_DENSITY_HIGH = 1.5
"""Top of the sampled ``density`` range (the family parameter); attractor regions are sized for it."""

MIN_GAP = 1.4
"""Least clearance between two generated obstacles, or an obstacle and a wall [m]: two people walking
opposite ways pass each other (narrower gaps jam head-on streams in the simulator)."""

_EDGE = 1.5
"""Depth of entrance/exit strips along the bounds [m]."""

_SPECIFIC_FLOW = 1.5
"""Bottleneck capacity used to size arrival rates [ped/(m s)] (measured: about 1.5-1.9)."""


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
    return max(least, nominal_rate * _DENSITY_HIGH * probability * dwell / _STANDING_DENSITY)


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
