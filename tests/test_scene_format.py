"""The scene file format: parsing, every validation rule naming its field, and fuzzing."""

from __future__ import annotations

import copy
import math
import os
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import testbed.scene.toml_format as toml_format
from testbed.errors import UserError
from testbed.scene import (Circle, Polygon, Rectangle, Scene, SceneError, Wall, load_scene, parse_scene, scene_to_dict,
                           validate_scene)


def base() -> dict:
    """A small valid scene: a 20 x 10 m room, a pillar, two flows, one attractor."""
    return {
        "name": "base",
        "bounds": {"xmin": 0.0, "ymin": 0.0, "xmax": 20.0, "ymax": 10.0},
        "obstacles": [
            {"type": "circle", "center": [10.0, 5.0], "radius": 0.5},
            {"type": "rectangle", "center": [5.0, 9.0], "size": [2.0, 1.0], "angle": 10},
            {"type": "wall", "start": [15.0, 0.0], "end": [15.0, 2.0], "thickness": 0.2},
            {"type": "polygon", "vertices": [[3.0, 1.0], [4.0, 1.0], [3.5, 2.0]]},
        ],
        "regions": {
            "west": {"type": "rectangle", "center": [1.0, 5.0], "size": [1.5, 6.0]},
            "east": {"type": "rectangle", "center": [19.0, 5.0], "size": [1.5, 6.0]},
            "kiosk": {"type": "circle", "center": [10.0, 2.5], "radius": 1.0},
        },
        "flows": [
            {"name": "eastbound", "source": "west", "sink": "east", "rate": 0.5},
            {"name": "westbound", "source": "east", "sink": "west", "rate": 0.3, "group_share": 0.2,
             "group_size": [2, 4], "waypoints": ["kiosk"]},
        ],
        "attractors": [{"name": "kiosk", "region": "kiosk", "probability": 0.2, "flows": ["eastbound"]}],
        "pedestrians": {"speed_mean": 1.3},
        "domain": {"flow_mix": {"eastbound": 2.0}},
        "sim": {"max_population": 80, "initial_population": 10},
    }


def docstring_example() -> str:
    doc = toml_format.__doc__
    block = doc[doc.index("::\n\n    name") + 3 : doc.index("Errors are")]
    return "\n".join(line[4:] for line in block.splitlines())


def test_base_scene_parses_into_dataclasses():
    scene = parse_scene(base(), "mem.toml")
    assert isinstance(scene, Scene) and scene.source == "mem.toml"
    assert [type(o) for o in scene.obstacles] == [Circle, Rectangle, Wall, Polygon]
    assert scene.obstacles[1].angle == 10.0 and isinstance(scene.obstacles[1].angle, float)
    assert scene.flows[1].waypoints == ("kiosk",) and scene.flows[1].group_size == (2, 4)
    assert scene.attractors[0].flows == ("eastbound",) and scene.attractors[0].dwell_mean == 5.0
    assert scene.pedestrians.speed_mean == 1.3 and scene.pedestrians.speed_max == 2.2
    assert scene.domain.rate_multiplier("eastbound") == 2.0
    assert scene.sim.initial_population == 10
    assert scene.region("kiosk").shape == Circle((10.0, 2.5), 1.0)


def test_docstring_example_loads(tmp_path):
    path = tmp_path / "example.toml"
    path.write_text(docstring_example())
    scene = load_scene(path)
    assert scene.name == "kiosk_corridor" and scene.source == str(path)
    assert len(scene.obstacles) == 4 and len(scene.flows) == 2 and len(scene.attractors) == 1
    assert parse_scene(scene_to_dict(scene), str(path)) == scene


def test_scene_to_dict_round_trips():
    scene = parse_scene(base(), "x")
    again = parse_scene(scene_to_dict(scene), "x")
    assert again == scene
    validate_scene(again)


def set_path(data: dict, path: str, value) -> dict:
    """Set ``data`` at a dotted path with [i] indices; value DELETE removes the key."""
    keys = [int(k) if k.isdigit() else k for k in re.findall(r"[^.\[\]]+", path)]
    node = data
    for k in keys[:-1]:
        node = node[k]
    if value is DELETE:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return data


DELETE = object()

# (path to change, new value, field the error must name, words the reason must contain)
CASES = [
    ("bound", {}, "bound", "did you mean 'bounds'"),
    ("regions.west.cneter", [1.0, 5.0], "regions.west.cneter", "did you mean 'center'"),
    ("flows.0.rat", 1.0, "flows[0].rat", "did you mean 'rate'"),
    ("name", DELETE, "name", "missing required key"),
    ("bounds.xmax", DELETE, "bounds.xmax", "missing required key"),
    ("flows.1.source", DELETE, "flows[1].source", "missing required key"),
    ("name", 3, "name", "expected a string"),
    ("flows.1.rate", True, "flows[1].rate", "expected a number, got a boolean"),
    ("flows.1.rate", "fast", "flows[1].rate", "expected a number"),
    ("flows.1.rate", -0.5, "flows[1].rate", ">= 0"),
    ("flows.0.rate", math.nan, "flows[0].rate", "finite"),
    ("bounds.xmax", math.inf, "bounds.xmax", "finite"),
    ("bounds.xmax", -1.0, "bounds.xmax", "must be > xmin"),
    ("bounds.ymin", 1e9, "bounds.ymin", "magnitude"),
    ("obstacles.0.radius", 0.0, "obstacles[0].radius", "> 0"),
    ("obstacles.0.radius", -1.0, "obstacles[0].radius", "> 0"),
    ("obstacles.1.size", [2.0, 0.0], "obstacles[1].size[1]", "> 0"),
    ("obstacles.1.size", [2.0], "obstacles[1].size", "expected 2 numbers"),
    ("obstacles.2.thickness", 0, "obstacles[2].thickness", "> 0"),
    ("obstacles.2.end", [15.0, 0.0], "obstacles[2].end", "zero length"),
    ("obstacles.0.type", "circel", "obstacles[0].type", "did you mean 'circle'"),
    ("obstacles.0.type", DELETE, "obstacles[0].type", "missing"),
    ("obstacles.0.vertices", [[1, 1], [2, 2], [1, 2]], "obstacles[0].vertices", "unknown key"),
    ("obstacles.3.vertices", [[3.0, 1.0], [4.0, 1.0]], "obstacles[3].vertices", ">= 3 vertices"),
    ("obstacles.3.vertices", [[3, 1], [4, 2], [4, 1], [3, 2]], "obstacles[3].vertices", "not a simple polygon"),
    ("obstacles.3.vertices", [[3, 1], [4, 1], [5, 1]], "obstacles[3].vertices", "polygon"),
    ("obstacles.3.vertices", [[3, 1], [4, 1], "x"], "obstacles[3].vertices[2]", "expected an array"),
    ("obstacles.0.center", [30.0, 5.0], "obstacles[0]", "entirely outside the bounds"),
    ("obstacles", {"type": "circle"}, "obstacles", "expected an array"),
    ("obstacles.1", 5, "obstacles[1]", "expected a table"),
    ("regions", [], "regions", "expected a table"),
    ("regions.kiosk.type", "polygon", "regions.kiosk.type", "must be one of rectangle, circle"),
    ("regions.kiosk.radius", -2.0, "regions.kiosk.radius", "> 0"),
    ("regions.west.center", [-5.0, 5.0], "regions.west.center", "outside the bounds"),
    ("regions.east.size", [1.5, 30.0], "regions.east", "mostly outside the bounds"),
    ("regions.kiosk.center", [10.0, 5.0], "regions.kiosk.center", "inside obstacles[0]"),
    ("flows.0.sink", "eastt", "flows[0].sink", "did you mean 'east'"),
    ("flows.0.source", "nowhere", "flows[0].source", "unknown region 'nowhere'"),
    ("flows.1.waypoints", ["kiosk", "plaza"], "flows[1].waypoints[1]", "unknown region"),
    ("flows.1.waypoints", "kiosk", "flows[1].waypoints", "expected an array"),
    ("flows.1.name", "eastbound", "flows[1].name", "duplicate name"),
    ("flows.0.sink", "west", "flows[0].sink", "equals source"),
    ("flows.1.group_share", 1.5, "flows[1].group_share", "<= 1"),
    ("flows.1.group_share", -0.1, "flows[1].group_share", ">= 0"),
    ("flows.1.group_size", [4, 2], "flows[1].group_size", "min (4) must be <= max (2)"),
    ("flows.1.group_size", [2.0, 3], "flows[1].group_size[0]", "expected an integer"),
    ("flows.1.group_size", [0, 3], "flows[1].group_size[0]", ">= 1"),
    ("attractors.0.probability", 1.01, "attractors[0].probability", "<= 1"),
    ("attractors.0.probability", -0.01, "attractors[0].probability", ">= 0"),
    ("attractors.0.dwell_std", -1, "attractors[0].dwell_std", ">= 0"),
    ("attractors.0.region", "kisok", "attractors[0].region", "did you mean 'kiosk'"),
    ("attractors.0.flows", ["northbound"], "attractors[0].flows[0]", "unknown flow"),
    ("attractors.0.name", DELETE, "attractors[0].name", "missing"),
    ("pedestrians.speed_min", 3.0, "pedestrians.speed_min", "<= speed_max"),
    ("pedestrians.speed_mean", 0.3, "pedestrians.speed_mean", "must lie in [speed_min, speed_max]"),
    ("pedestrians.radius_min", 0.35, "pedestrians.radius_min", "<= radius_max"),
    ("pedestrians.radius_max", 2.0, "pedestrians.radius_max", "<= 1 m"),
    ("pedestrians.speed_std", -0.1, "pedestrians.speed_std", ">= 0"),
    ("pedestrians.speed", 1.0, "pedestrians.speed", "did you mean"),
    ("domain.speed_scale", 0.0, "domain.speed_scale", "> 0"),
    ("domain.sensor_noise", -0.1, "domain.sensor_noise", ">= 0"),
    ("domain.flow_mix", {"eastbnd": 1.0}, "domain.flow_mix.eastbnd", "did you mean 'eastbound'"),
    ("domain.flow_mix", {"eastbound": -1.0}, "domain.flow_mix.eastbound", ">= 0"),
    ("domain.flow_mix", [1.0], "domain.flow_mix", "expected a table"),
    ("sim.max_population", 10.5, "sim.max_population", "expected an integer"),
    ("sim.max_population", 0, "sim.max_population", ">= 1"),
    ("sim.initial_population", 100, "sim.initial_population", "<= max_population (80)"),
]


@pytest.mark.parametrize("path,value,field,words", CASES, ids=[f"{c[0]}={c[1]!r}"[:60] for c in CASES])
def test_each_error_names_its_field(path, value, field, words):
    data = set_path(base(), path, value)
    with pytest.raises(SceneError) as info:
        parse_scene(data, "case.toml")
    err = info.value
    assert err.field == field, str(err)
    assert words in err.reason, str(err)
    assert str(err) == f"case.toml: {field}: {err.reason}"
    assert isinstance(err, UserError) and isinstance(err, ValueError)


def test_integers_are_accepted_where_floats_are_expected():
    data = base()
    data["bounds"] = {"xmin": 0, "ymin": 0, "xmax": 20, "ymax": 10}
    data["flows"][0]["rate"] = 1
    scene = parse_scene(data)
    assert scene.bounds.xmax == 20.0 and isinstance(scene.bounds.xmax, float)
    assert scene.flows[0].rate == 1.0 and isinstance(scene.flows[0].rate, float)


def with_wall(data: dict, gap: float | None) -> dict:
    """A wall across the room at x = 12, with a door of ``gap`` [m] (None: closed)."""
    if gap is None:
        data["obstacles"].append({"type": "rectangle", "center": [12.0, 5.0], "size": [0.2, 10.0]})
    else:
        lo, hi = 5.0 - gap / 2, 5.0 + gap / 2
        data["obstacles"] += [
            {"type": "rectangle", "center": [12.0, lo / 2], "size": [0.2, lo]},
            {"type": "rectangle", "center": [12.0, (hi + 10.0) / 2], "size": [0.2, 10.0 - hi]},
        ]
    return data


def test_a_wall_across_the_room_makes_the_sink_unreachable():
    with pytest.raises(SceneError) as info:
        parse_scene(with_wall(base(), None), "w.toml")
    assert info.value.field == "flows[0].sink"
    assert "cannot be reached from 'west'" in info.value.reason


def test_a_door_narrower_than_a_person_blocks_and_a_wide_one_does_not():
    parse_scene(with_wall(base(), 1.0))
    parse_scene(with_wall(base(), 0.5))  # 0.5 m > 2 x radius_min 0.2
    with pytest.raises(SceneError) as info:
        parse_scene(with_wall(base(), 0.3))
    assert info.value.field == "flows[0].sink"
    data = with_wall(base(), 0.5)
    data["pedestrians"].update(radius_min=0.28, radius_max=0.3)  # now 0.56 m bodies do not fit
    with pytest.raises(SceneError):
        parse_scene(data)


def test_unreachable_waypoint_and_attractor_are_named():
    data = base()
    # A closed box around a new region in the south-east corner.
    data["regions"]["vault"] = {"type": "circle", "center": [17.5, 8.0], "radius": 0.5}
    data["obstacles"] += [
        {"type": "wall", "start": [16.0, 6.5], "end": [19.0, 6.5]},
        {"type": "wall", "start": [16.0, 6.5], "end": [16.0, 9.5]},
        {"type": "wall", "start": [16.0, 9.5], "end": [19.0, 9.5]},
        {"type": "wall", "start": [19.0, 6.5], "end": [19.0, 9.5]},
    ]
    data["regions"]["east"] = {"type": "rectangle", "center": [19.0, 3.0], "size": [1.5, 4.0]}
    parse_scene(data)  # the box alone is fine while nobody needs to enter it
    route = copy.deepcopy(data)
    route["flows"][0]["waypoints"] = ["kiosk", "vault"]
    with pytest.raises(SceneError) as info:
        parse_scene(route)
    assert info.value.field == "flows[0].waypoints[1]" and "'vault' cannot be reached from 'kiosk'" in info.value.reason
    stop = copy.deepcopy(data)
    stop["attractors"][0]["region"] = "vault"
    with pytest.raises(SceneError) as info:
        parse_scene(stop)
    assert info.value.field == "attractors[0].region" and "flow 'eastbound'" in info.value.reason


def test_region_covered_by_inflated_obstacles_has_no_walkable_cell():
    data = base()
    # A 0.3 m wide slot between two boxes: free in geometry, closed once inflated by 0.2 m.
    data["obstacles"] += [
        {"type": "rectangle", "center": [7.0, 3.0], "size": [2.0, 2.0]},
        {"type": "rectangle", "center": [7.0, 5.3], "size": [2.0, 2.0]},
    ]
    data["regions"]["slot"] = {"type": "rectangle", "center": [7.0, 4.15], "size": [1.8, 0.28]}
    data["flows"][0]["waypoints"] = ["slot"]
    with pytest.raises(SceneError) as info:
        parse_scene(data)
    assert info.value.field == "regions.slot" and "no walkable cell" in info.value.reason


def test_region_mostly_covered_with_a_free_centre():
    data = base()
    data["obstacles"] += [
        {"type": "rectangle", "center": [7.0, 3.0], "size": [2.0, 2.0]},
        {"type": "rectangle", "center": [7.0, 5.3], "size": [2.0, 2.0]},
    ]
    data["regions"]["slot"] = {"type": "rectangle", "center": [7.0, 4.15], "size": [1.8, 2.0]}  # 85% covered
    with pytest.raises(SceneError) as info:
        parse_scene(data)
    assert info.value.field == "regions.slot" and "mostly inside obstacles (85%" in info.value.reason


def test_duplicate_attractor_names():
    data = base()
    data["attractors"].append(dict(data["attractors"][0]))
    with pytest.raises(SceneError) as info:
        parse_scene(data)
    assert info.value.field == "attractors[1].name" and "also attractors[0]" in info.value.reason


def test_minimal_scene_without_flows():
    scene = parse_scene({"name": "empty", "bounds": {"xmin": 0, "ymin": 0, "xmax": 1, "ymax": 1}})
    assert scene.flows == () and scene.obstacles == () and scene.pedestrians == type(scene.pedestrians)()


# -- files ----------------------------------------------------------------------------------------


def test_toml_syntax_error_names_file_and_line(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('name = "x"\n[bounds]\nxmin = 0\nxmax = = 3\n')
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert info.value.source == str(path)
    assert info.value.field.startswith("line 4")
    assert info.value.reason.startswith("invalid TOML")


def test_file_problems(tmp_path):
    with pytest.raises(SceneError, match="no such file"):
        load_scene(tmp_path / "missing.toml")
    with pytest.raises(SceneError, match="is a directory"):
        load_scene(tmp_path)
    (tmp_path / "latin1.toml").write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(SceneError, match="not UTF-8"):
        load_scene(tmp_path / "latin1.toml")


def test_error_in_file_carries_the_path(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(docstring_example().replace("rate = 0.4", "rate = -0.4"))
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert str(info.value) == f"{path}: flows[1].rate: must be >= 0, got -0.4"


# -- fuzzing -------------------------------------------------------------------------------------

toml_scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-50, max_value=50),
    st.text(max_size=8),
    st.sampled_from(["polygon", "rectangle", "circle", "wall", "west", "east", "kiosk", "eastbound"]),
)
toml_values = st.recursive(
    toml_scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.text(max_size=6) | st.sampled_from(list(base())), inner, max_size=4),
    ),
    max_leaves=12,
)


def assert_loads_or_scene_error(call) -> None:
    try:
        result = call()
    except SceneError as err:
        assert not err.reason.startswith("internal error"), str(err)
    else:
        assert isinstance(result, Scene)


# SCENE_FUZZ_EXAMPLES=5000 pytest tests/test_scene_format.py -k fuzz  for a long run.
FUZZ = settings(max_examples=int(os.environ.get("SCENE_FUZZ_EXAMPLES", "150")), deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(toml_values)
def test_fuzz_random_values(data):
    assert_loads_or_scene_error(lambda: parse_scene(data, "fuzz"))


def all_paths(node, prefix=()):
    """Every (path tuple) into nested dicts/lists, including the root's children."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in items:
        yield prefix + (key,)
        yield from all_paths(child, prefix + (key,))


BASE_PATHS = list(all_paths(base()))


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(BASE_PATHS), st.sampled_from(["set", "delete", "add"]), toml_values), min_size=1, max_size=3))
def test_fuzz_mutated_valid_scene(mutations):
    data = base()
    for path, action, value in mutations:
        node = data
        try:
            for key in path[:-1]:
                node = node[key]
            last = path[-1]
            if action == "set":
                node[last] = value
            elif action == "delete":
                del node[last]
            elif isinstance(node[last], dict):
                node[last]["extra_" + str(len(node[last]))] = value
            elif isinstance(node[last], list):
                node[last].append(value)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed or replaced this path
    assert_loads_or_scene_error(lambda: parse_scene(data, "fuzz"))


@FUZZ
@given(st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
def test_fuzz_random_bytes(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("fuzz") / "scene.toml"
    path.write_bytes(raw)
    assert_loads_or_scene_error(lambda: load_scene(path))


@FUZZ
@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True),
       st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_fuzz_geometry_numbers(a, b, c, d):
    data = base()
    data["obstacles"][3]["vertices"] = [[a, b], [c, d], [3.5, 2.0], [b, c]]
    data["regions"]["kiosk"] = {"type": "rectangle", "center": [c, d], "size": [abs(a) if math.isfinite(a) else a, 2.0]}
    assert_loads_or_scene_error(lambda: parse_scene(data, "fuzz"))
