"""Walkway families: corridor, bottleneck, obstacle field, crossing, junction (the first five)."""

from __future__ import annotations

import math

import numpy as np
import shapely

from scenes.procedural.family import Param, family
from scenes.procedural.tables import (MIN_GAP, _EDGE, _SPECIFIC_FLOW, _bounds, _circle, _edge_region, _flow, _geometry,
                                      _max_population, _r, _rect, _scene_table, _standing_area)
from testbed.scene import SceneError

__all__ = ["corridor", "bottleneck", "obstacle_field", "crossing", "junction"]


@family({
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


@family({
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


@family({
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


@family({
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


@family({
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
