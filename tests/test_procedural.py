"""Procedural layout families: always valid, deterministic per seed, parameters honoured."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import shapely

from scenes import resolve_scene
from scenes.procedural import FAMILIES, MIN_GAP, Family, sample_scene
from testbed.geometry import free_space
from testbed.scene import SceneError
from testbed.scene import parse_scene, scene_to_dict, validate_scene

SEEDS = range(50)


def layout_key(scene) -> str:
    """Everything about a scene except its name and source, as a comparable string."""
    data = scene_to_dict(scene)
    data.pop("name")
    data.pop("description", None)
    return json.dumps(data, sort_keys=True)


def test_registry():
    assert {"corridor", "bottleneck", "obstacle_field", "crossing", "junction"} <= set(FAMILIES)
    for name, fam in FAMILIES.items():
        assert isinstance(fam, Family) and fam.name == name and callable(fam) and fam.doc
        assert "density" in fam.params
        for pname, p in fam.params.items():
            assert p.doc, f"{name}.{pname} needs a doc"
            if not p.choices:
                lo, hi = p.limits or (p.low, p.high)
                assert lo <= p.low <= p.default <= p.high <= hi, f"{name}.{pname}"


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_fifty_seeds_validate_and_differ(family):
    keys = set()
    for seed in SEEDS:
        scene = sample_scene(family, seed)
        validate_scene(scene)  # sample_scene already parsed it; the Scene itself passes too
        again = parse_scene(scene_to_dict(scene), scene.source)
        assert again == scene
        assert scene.flows and sum(f.rate for f in scene.flows) > 0
        keys.add(layout_key(scene))
    assert len(keys) == len(SEEDS)


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_same_seed_same_scene(family):
    assert sample_scene(family, 11) == sample_scene(family, 11)
    assert FAMILIES[family](5) == FAMILIES[family](5)
    a = FAMILIES[family](np.random.default_rng(5))
    b = FAMILIES[family](np.random.default_rng(5))
    assert a == b and "seed=" not in a.source


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_source_spec_rebuilds_the_scene(family):
    scene = sample_scene(family, 23)
    assert scene.source.startswith(f"procedural:{family}?") and "seed=23" in scene.source
    assert resolve_scene(scene.source) == scene
    called = FAMILIES[family](7, density=0.8)
    assert resolve_scene(called.source) == called and "seed=7" in called.source


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_density_scales_rates_and_keeps_the_layout(family):
    one = sample_scene(family, 8, density=1.0)
    two = sample_scene(family, 8, density=2.0)
    assert one.obstacles == two.obstacles and one.regions == two.regions
    r1 = np.array([f.rate for f in one.flows])
    r2 = np.array([f.rate for f in two.flows])
    np.testing.assert_allclose(r2, 2 * r1, rtol=0.02, atol=1e-3)


def test_overrides_are_honoured_and_do_not_shift_other_draws():
    base = sample_scene("corridor", 4)
    narrow = sample_scene("corridor", 4, width=3.0)
    assert narrow.bounds.height == 3.0 and narrow.bounds.width == base.bounds.width
    s = sample_scene("crossing", 2, flow_count=5, pillar_grid=3, stop_probability=0.1)
    assert len(s.flows) == 5 and s.attractors[0].probability == 0.1
    assert 0 < len(s.obstacles) <= 9
    assert len(sample_scene("crossing", 2, pillar_grid=0).obstacles) == 0
    assert len(sample_scene("junction", 1, arms=3).regions) == 3
    assert len(sample_scene("junction", 1, arms=4).regions) == 4
    field = sample_scene("obstacle_field", 6, shapes="polygon", obstacle_count=12)
    assert field.obstacles and all(type(o).__name__ == "Polygon" for o in field.obstacles)


def test_junction_turn_share():
    straight = sample_scene("junction", 3, arms=4, turn_share=0.0)
    assert all({f.source, f.sink} in ({"east", "west"}, {"north", "south"}) for f in straight.flows)
    turning = sample_scene("junction", 3, arms=4, turn_share=1.0)
    assert all({f.source, f.sink} not in ({"east", "west"}, {"north", "south"}) for f in turning.flows)


@pytest.mark.parametrize("door_count,door_width", [(1, 0.8), (2, 1.2), (3, 1.6)])
def test_bottleneck_doors_have_the_asked_width(door_count, door_width):
    scene = sample_scene("bottleneck", 9, door_count=door_count, door_width=door_width, room_width=12.0)
    depth = scene.obstacles[0].center[0]
    free = free_space(scene).intersection(shapely.LineString([(depth, 0.0), (depth, scene.bounds.ymax)]))
    parts = getattr(free, "geoms", [free])
    assert sorted(round(p.length, 3) for p in parts) == [door_width] * door_count


def test_obstacle_field_keeps_obstacles_apart():
    for seed in range(5):
        scene = sample_scene("obstacle_field", seed, obstacle_count=40)
        geoms = [o.to_shapely() for o in scene.obstacles]
        box = scene.bounds.to_shapely().exterior
        for a, b in itertools.combinations(geoms, 2):
            assert a.distance(b) >= MIN_GAP - 1e-3
        assert all(g.distance(box) >= MIN_GAP for g in geoms)


def test_bad_parameters_raise_scene_errors_naming_them():
    with pytest.raises(SceneError) as info:
        sample_scene("corridor", 0, lenght=20)
    assert info.value.field == "lenght" and "unknown parameter" in info.value.reason
    with pytest.raises(SceneError) as info:
        FAMILIES["bottleneck"](0, door_width=50.0)
    assert info.value.field == "door_width"
    with pytest.raises(SceneError) as info:
        FAMILIES["bottleneck"](0, door_count=3, door_width=3.0, room_width=8.0)
    assert info.value.field == "door_width" and "do not fit" in info.value.reason
    with pytest.raises(SceneError) as info:
        FAMILIES["junction"](0, arms=2.5)
    assert info.value.field == "arms"
    with pytest.raises(SceneError) as info:
        FAMILIES["obstacle_field"](0, shapes="hexagon")
    assert info.value.field == "shapes"
    with pytest.raises(SceneError) as info:
        sample_scene("maze", 0)
    assert "known: corridor" in info.value.reason
