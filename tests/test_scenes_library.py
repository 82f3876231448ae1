"""The built-in scene library, the scene-spec resolver and the ``testbed scenes`` command."""

from __future__ import annotations

import math

import pytest
import shapely

from scenes import SCENES_DIR, list_scenes, load_builtin, resolve_scene, scene_path
from testbed.cli import main
from testbed.errors import UserError
from testbed.geometry import free_space
from testbed.scene import Circle, Scene, SceneError

REQUIRED = [
    "plaza_crossing", "corridor_bidirectional", "bottleneck_door", "t_junction",
    "plaza_pillars", "station_concourse", "street_crossing", "obstacle_field",
]


def expected_population(scene: Scene) -> tuple[float, float]:
    """Little's law with straight-line routes at the mean speed: (walking, standing) people."""
    walking = standing = 0.0
    for f in scene.flows:
        stops = [scene.region(r).center for r in (f.source, *f.waypoints, f.sink)]
        length = sum(math.dist(a, b) for a, b in zip(stops, stops[1:]))  # [m]
        mean_group = (f.group_size[0] + f.group_size[1]) / 2
        people_rate = f.rate * (1 + f.group_share * (mean_group - 1))  # [ped/s]
        walking += people_rate * length / scene.pedestrians.speed_mean
        for a in scene.attractors:
            if not a.flows or f.name in a.flows:
                standing += people_rate * a.probability * a.dwell_mean
    return walking, standing


def test_library_has_the_required_layouts():
    names = list_scenes()
    assert set(REQUIRED) <= set(names) and len(names) >= 8


@pytest.mark.parametrize("name", list_scenes())
def test_builtin_scene_is_valid_and_moderately_dense(name):
    scene = load_builtin(name)
    assert scene.name == name and scene.description
    assert scene.source == str(scene_path(name)) and scene_path(name).parent == SCENES_DIR
    assert scene.flows
    walking, standing = expected_population(scene)
    area = free_space(scene).area
    assert (walking + standing) / area < 0.3, "nominal density should stay moderate [ped/m^2]"
    assert walking + standing + scene.sim.initial_population < 0.6 * scene.sim.max_population
    if scene.attractors:
        assert 0.03 <= standing / (walking + standing) <= 0.30


def test_some_scenes_make_people_stand():
    with_stops = [n for n in list_scenes() if load_builtin(n).attractors]
    assert len(with_stops) >= 4


def free_intervals(scene: Scene, line) -> list[float]:
    """Lengths [m] of the free pieces of a line through the scene."""
    free = free_space(scene).intersection(shapely.LineString(line))
    parts = getattr(free, "geoms", [free])
    return sorted(round(p.length, 3) for p in parts if p.length > 0)


def test_bottleneck_door_is_one_metre():
    scene = load_builtin("bottleneck_door")
    assert free_intervals(scene, [(10.0, 0.0), (10.0, 10.0)]) == [1.0]
    assert scene.flows[0].rate < 1.5  # below the door's capacity [ped/s]


def test_corridor_dimensions_and_both_directions():
    scene = load_builtin("corridor_bidirectional")
    assert (scene.bounds.width, scene.bounds.height) == (30.0, 5.0)
    sources = {scene.region(f.source).center[0] < 15 for f in scene.flows}
    assert sources == {True, False}


def test_station_has_five_gates_and_t_junction_three_ends():
    gates = free_intervals(load_builtin("station_concourse"), [(20.0, 0.0), (20.0, 20.0)])
    assert gates == [1.2] * 5
    t = load_builtin("t_junction")
    assert {n for f in t.flows for n in (f.source, f.sink)} == {"west", "east", "south"}
    assert free_intervals(t, [(0.0, 6.0), (30.0, 6.0)]) == [4.0]  # the stem is 4 m wide


def test_street_is_crossed_only_at_the_crosswalk():
    scene = load_builtin("street_crossing")
    assert free_intervals(scene, [(0.0, 8.0), (40.0, 8.0)]) == [4.0]
    crossing = [f for f in scene.flows if f.waypoints]
    assert crossing and all(set(f.waypoints) == {"curb_south", "curb_north"} for f in crossing)


def test_plaza_pillars_grid():
    pillars = [o for o in load_builtin("plaza_pillars").obstacles if isinstance(o, Circle)]
    assert len(pillars) == 16 and len({o.center for o in pillars}) == 16


# -- resolver ------------------------------------------------------------------------------------


def test_resolve_builtin_path_and_procedural(tmp_path):
    assert resolve_scene("t_junction") == load_builtin("t_junction")
    copy = tmp_path / "mine.toml"
    copy.write_text(scene_path("t_junction").read_text())
    assert resolve_scene(str(copy)).obstacles == load_builtin("t_junction").obstacles
    a = resolve_scene("procedural:corridor?width=4&seed=3")
    assert a.bounds.height == 4.0 and a.name == "corridor_3"
    assert resolve_scene("procedural:corridor?width=4", seed=3) == a
    assert resolve_scene("procedural:corridor?width=4&seed=3", seed=99) == a
    assert resolve_scene("procedural:corridor?width=4", seed=4) != a
    assert resolve_scene(a.source) == a  # the recorded spec rebuilds the scene
    assert resolve_scene("procedural:obstacle_field?shapes=circle&seed=1").obstacles
    assert resolve_scene("procedural:junction") == resolve_scene("procedural:junction?seed=0")


@pytest.mark.parametrize(
    "spec,words",
    [
        ("nope", "built-in scenes: bottleneck_door"),
        ("", "empty scene spec"),
        ("procedural:maze", "families: corridor"),
        ("procedural:corridor?widht=4", "unknown parameter"),
        ("procedural:corridor?width=-4", "must lie in"),
        ("procedural:corridor?width=wide", "expected a finite number"),
        ("procedural:corridor?seed=1.5", "seed: expected an integer"),
        ("procedural:corridor?seed=-1", "seed: expected an integer >= 0"),
        ("procedural:corridor?width", "cannot parse"),
        ("missing/scene.toml", "no such file"),
    ],
)
def test_resolve_errors_are_user_errors(spec, words):
    with pytest.raises(UserError) as info:
        resolve_scene(spec)
    assert words in str(info.value)


# -- CLI -----------------------------------------------------------------------------------------


def test_cli_list_and_show(capsys):
    assert main(["scenes", "list"]) == 0
    out = capsys.readouterr().out
    for name in REQUIRED:
        assert name in out
    assert "obstacle_field" in out and "params:" in out
    assert main(["scenes", "show", "station_concourse"]) == 0
    out = capsys.readouterr().out
    assert "bounds: x [0, 40] y [0, 20]" in out and "obstacles: 15" in out and "inbound_north" in out
    assert main(["scenes", "show", "procedural:bottleneck?door_count=2&seed=1"]) == 0
    assert "source: procedural:bottleneck?" in capsys.readouterr().out
    assert main(["scenes", "show", "nope"]) == 2
    assert "unknown scene 'nope'" in capsys.readouterr().err


def test_cli_validate(tmp_path, capsys):
    good = str(scene_path("bottleneck_door"))
    bad = tmp_path / "bad.toml"
    rate = next(line for line in scene_path("bottleneck_door").read_text().splitlines() if line.startswith("rate = "))
    bad.write_text(scene_path("bottleneck_door").read_text().replace(rate, "rate = -0.9"))
    assert main(["scenes", "validate", good]) == 0
    assert capsys.readouterr().out.startswith("OK")
    assert main(["scenes", "validate", good, str(bad)]) == 1
    out = capsys.readouterr().out
    assert f"ERROR {bad}: flows[0].rate: must be >= 0, got -0.9" in out and "1 of 2 valid" in out


def test_scene_error_is_raised_for_builtin_typos():
    with pytest.raises(SceneError):
        resolve_scene("procedural:bottleneck?door_count=10&room_width=5")
