"""Places where people are recorded: street fronts, forecourts, plazas, stops, gate lines."""

from __future__ import annotations

import math

import shapely

from scenes.procedural.family import Param, family
from scenes.procedural.tables import (MIN_GAP, _EDGE, _bounds, _circle, _edge_region, _flow, _geometry,
                                      _max_population, _r, _rect, _scene_table, _standing_area)
from testbed.scene import SceneError

__all__ = ["sidewalk", "forecourt", "plaza_groups", "transit_stop", "gate_line"]


@family({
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


@family({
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


@family({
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


@family({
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


@family({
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
