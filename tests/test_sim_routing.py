"""Routing fields: paths go through doors and around pillars, keep clearance from walls."""

import numpy as np
import pytest

from sim_scenes import DOOR_Y, door_scene
from testbed.scene import Bounds, Flow, Rectangle, Region, Scene, SceneError, Wall
from testbed.sim import Simulator
from testbed.sim.clearance import exact_clearance
from testbed.sim.routing import RouteMap, RoutingParams, route_map


def test_traced_route_passes_through_the_door_and_around_the_pillar():
    scene = door_scene()
    field = RouteMap(scene).field(scene.region("east"))
    starts = np.array([[1.0, 1.0], [1.0, 9.0], [3.0, 5.1], [3.0, 4.95], [8.0, 0.5]])
    path = field.trace(starts, step=0.1)
    end = path[-1]
    assert scene.region("east").contains(end).all()
    for k in range(len(starts)):
        p = path[:, k]
        crossing = np.flatnonzero((p[:-1, 0] < 10) & (p[1:, 0] >= 10))
        assert crossing.size >= 1
        y = p[crossing[0], 1]
        assert DOOR_Y[0] + 0.2 < y < DOOR_Y[1] - 0.2, f"start {starts[k]} crosses the wall at y={y}"
        # keeps clear of the pillar and the walls (body radius 0.25 m fits everywhere on the path)
        assert exact_clearance(scene, p).min() > 0.25


def test_distance_decreases_along_the_route():
    scene = door_scene()
    field = RouteMap(scene).field(scene.region("east"))
    path = field.trace(np.array([[1.0, 1.0]]), step=0.2)[:, 0]
    d = field.distance_at(path)
    assert np.all(np.diff(d)[:-3] < 0)


def test_fields_are_cached_per_scene():
    scene = door_scene()
    a = route_map(scene, RoutingParams())
    assert route_map(scene, RoutingParams()) is a
    assert a.field(scene.region("east")) is a.field(scene.region("east"))


def test_unreachable_sink_raises_scene_error_naming_the_flow():
    box = tuple(Wall(s, e, 0.2) for s, e in [((14, 2), (18, 2)), ((18, 2), (18, 8)), ((18, 8), (14, 8)), ((14, 8), (14, 2))])
    scene = Scene("boxed", Bounds(0, 0, 20, 10), box,
                  (Region("start", Rectangle((2, 5), (1, 1))), Region("goal", Rectangle((16, 5), (1, 1)))),
                  (Flow("in", "start", "goal", 1.0),))
    field = RouteMap(scene).field(scene.region("goal"))
    assert not field.reachable_at(np.array([[2.0, 5.0]]))[0]
    assert field.reachable_at(np.array([[16.0, 6.0]]))[0]
    with pytest.raises(SceneError, match=r"flows\[0\].*goal"):
        Simulator(scene, seed=0)
