"""The simulator's small-input and kept-state shortcuts give the same floats, bit for bit, as the
general paths: clearance queries of a few points (Python floats) against the array path, with and
without exact refinements, and the world's kept state read across adds and removals against a
fresh batch read."""

import numpy as np
import pytest
import shapely

from scenes import resolve_scene
from sim_scenes import door_scene
from testbed.experiments.bench_sim import bench_scene
from testbed.sim.clearance import ClearanceField
from testbed.sim.world import PhysicsWorld


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _probe_points(scene, rng: np.random.Generator) -> np.ndarray:
    """Points all over (and a bit beyond) the bounds, many close to or inside obstacle outlines,
    and the bounds' corners and edges (ties between edges)."""
    b = scene.bounds
    spread = rng.uniform([b.xmin - 0.5, b.ymin - 0.5], [b.xmax + 0.5, b.ymax + 0.5], (400, 2))
    outline = scene.obstacle_union().boundary
    along = shapely.line_interpolate_point(outline, rng.uniform(0, 1, 400), normalized=True)
    close = shapely.get_coordinates(along) + rng.normal(0, 0.3, (400, 2))
    mid = ((b.xmin + b.xmax) / 2, (b.ymin + b.ymax) / 2)
    ties = np.array([[b.xmin, b.ymin], [b.xmax, b.ymax], [mid[0], b.ymin], [b.xmin, mid[1]],
                     [b.xmin + 1.0, b.ymin + 1.0]])
    return np.concatenate([spread, close, ties])


@pytest.mark.parametrize("scene", [bench_scene(200), door_scene(), resolve_scene("station_concourse")],
                         ids=["pillars", "door", "station"])
def test_clearance_of_few_points_matches_the_array_path_bit_for_bit(scene):
    field = ClearanceField(scene)
    pts = _probe_points(scene, np.random.default_rng(0))
    d_all, n_all = field.clearance(pts)  # array path; most refinements in numpy
    assert (d_all < field.exact_within).sum() > 50
    one = [field.clearance(p[None]) for p in pts]  # Python-float path, one point at a time
    d_one, n_one = np.concatenate([d for d, _ in one]), np.concatenate([n for _, n in one])
    np.testing.assert_array_equal(_bits(d_one), _bits(d_all))
    np.testing.assert_array_equal(_bits(n_one), _bits(n_all))
    for start in range(0, len(pts), 40):  # array path with a few refinements in Python floats
        d, n = field.clearance(pts[start:start + 40])
        np.testing.assert_array_equal(_bits(d), _bits(d_all[start:start + 40]))
        np.testing.assert_array_equal(_bits(n), _bits(n_all[start:start + 40]))
    d_far, _ = field.clearance(np.array([[1e9, 2.0]]))  # far out: the array path handles it
    assert d_far[0] < -1e8


def test_kept_state_read_survives_adds_and_removals():
    world = PhysicsWorld(door_scene())
    rng = np.random.default_rng(1)
    world.add(rng.uniform(1, 9, (30, 2)), rng.normal(0, 1, (30, 2)), rng.uniform(0.2, 0.3, 30))
    for k in range(6):
        world.step(0.1)
        world.read_state()
        if k % 2:  # one move since the read: the kept read still is what the space holds
            world.move(np.array([3, 7]), rng.uniform(1, 9, (2, 2)), np.zeros((2, 2)))
        world.remove(np.array([0, 5 + k]))
        world.add(rng.uniform(1, 9, (3, 2)), rng.normal(0, 1, (3, 2)), np.full(3, 0.25))
        kept = world.read_state()
        world.invalidate()
        fresh = world.read_state()
        for a, b in zip(kept, fresh):
            np.testing.assert_array_equal(_bits(a), _bits(b))


def test_every_move_since_the_read_reaches_the_physics():
    """A move writes every body back as last read: the bodies of an earlier move since that read
    must keep their new positions (once they were put back, undoing a separation pass whenever a
    push-out followed it in the same substep)."""
    world = PhysicsWorld(door_scene())
    world.add(np.array([[2.0, 2.0], [3.0, 3.0], [4.0, 4.0]]), np.zeros((3, 2)), np.full(3, 0.2))
    world.read_state()
    world.move(np.array([0]), np.array([[2.5, 2.0]]), np.array([[0.1, 0.0]]))
    world.move(np.array([1]), np.array([[3.5, 3.0]]), np.array([[0.0, 0.2]]))
    kept, kept_v = world.read_state()
    world.invalidate()
    fresh, fresh_v = world.read_state()
    np.testing.assert_array_equal(fresh, [[2.5, 2.0], [3.5, 3.0], [4.0, 4.0]])
    np.testing.assert_array_equal(fresh_v, [[0.1, 0.0], [0.0, 0.2], [0.0, 0.0]])
    np.testing.assert_array_equal(kept, fresh)
    world.remove(np.array([2]))  # the kept read goes on across a removal
    pos, _ = world.read_state()
    world.invalidate()
    np.testing.assert_array_equal(pos, world.read_state()[0])
