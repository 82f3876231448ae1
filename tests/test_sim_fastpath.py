"""The simulator's vectorised shortcuts against the plain versions they replace: Verlet neighbour
lists with reused scratch, the kept state read, batched region tests, flat direction lookups."""

import numpy as np

from sim_scenes import door_scene
from testbed.scene import Circle, Rectangle, Region
from testbed.sim import RouteMap, SimConfig, Simulator, sample_directions
from testbed.sim.simulator import RegionShapes
from testbed.sim.steering import Agents, NeighbourList, SocialForceParams, interaction_force
from testbed.sim.world import PhysicsWorld


def _crowd(n: int, seed: int):
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, n)
    group = np.where(np.arange(n) % 5 == 0, np.arange(n) // 10, -1)
    return Agents(rng.uniform(0, 5, (n, 2)), rng.normal(0, 0.8, (n, 2)), rng.uniform(0.2, 0.3, n),
                  np.stack([np.cos(ang), np.sin(ang)], 1), rng.uniform(0.8, 1.6, n), rng.uniform(0.3, 0.7, n),
                  group)


def test_verlet_list_with_reused_scratch_matches_a_fresh_search():
    params = SocialForceParams(noise=0.0)
    robot = (np.array([[2.5, 2.5]]), np.array([0.35]), np.array([[0.3, 0.1]]))
    workspace = None
    for n, seed in ((60, 0), (25, 1), (80, 2)):  # the scratch grows, shrinks and grows again
        ag = _crowd(n, seed)
        d_wall = np.random.default_rng(seed).uniform(0.2, 3.0, n)
        n_wall = np.tile([0.0, 1.0], (n, 1))
        rng = np.random.default_rng(0)
        fresh = interaction_force(ag, params, d_wall, n_wall, rng, *robot)
        nl = NeighbourList(np.concatenate([ag.positions, robot[0]]), np.concatenate([ag.radii, robot[1]]), n,
                           params.cutoff + 0.7, ag.group, workspace=workspace)
        workspace = nl.workspace
        assert len(nl) > 0 and len(nl.other_i) > 0
        reused = interaction_force(ag, params, d_wall, n_wall, rng, *robot, pairs=nl)
        np.testing.assert_allclose(reused, fresh, rtol=1e-12, atol=1e-12)


def test_world_keeps_its_state_read_until_the_next_step():
    world = PhysicsWorld(door_scene())
    world.add(np.array([[2.0, 2.0], [3.0, 3.0]]), np.array([[1.0, 0.0], [0.0, 1.0]]), np.full(2, 0.2))
    pos, vel = world.read_state()
    pos[:] = -1.0  # callers get copies: the kept read is unharmed
    again, _ = world.read_state()
    np.testing.assert_array_equal(again, [[2.0, 2.0], [3.0, 3.0]])
    world.step(0.1)
    moved, _ = world.read_state()
    np.testing.assert_allclose(moved, [[2.1, 2.0], [3.0, 3.1]], atol=1e-9)
    world.remove(np.array([0]))
    left, _ = world.read_state()
    np.testing.assert_allclose(left, [[3.0, 3.1]], atol=1e-9)


def test_region_shapes_agree_with_region_contains():
    regions = [Region("r", Rectangle((1.0, 2.0), (3.0, 1.5), 30.0)), Region("c", Circle((4.0, 4.0), 1.2)),
               Region("s", Rectangle((0.0, 0.0), (2.0, 2.0)))]
    rng = np.random.default_rng(0)
    pts = rng.uniform(-3, 7, (5000, 2))
    which = rng.integers(0, 3, 5000)
    got = RegionShapes(regions).contains(which, pts)
    want = np.zeros(5000, bool)
    for k, region in enumerate(regions):
        want[which == k] = region.contains(pts[which == k])
    np.testing.assert_array_equal(got, want)
    assert 100 < want.sum() < 4900


def test_stacked_direction_lookup_matches_each_field():
    scene = door_scene()
    routes = RouteMap(scene)
    fields = [routes.field(scene.region(name)) for name in ("east", "west")]
    stack = np.stack([f.direction for f in fields])
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.5, -0.5], [20.5, 10.5], (3000, 2))  # some outside the grid: clamped
    which = rng.integers(0, 2, 3000)
    got = sample_directions(routes.grid, stack, which, pts)
    for k, f in enumerate(fields):
        np.testing.assert_allclose(got[which == k], f.direction_at(pts[which == k]), atol=1e-9)


def test_bounds_edges_give_inward_normals():
    sim = Simulator(door_scene(), seed=0, config=SimConfig(record=False))
    pts = np.array([[0.1, 5.0], [19.9, 7.0], [3.0, 0.1], [3.0, 9.9]])
    d, n = sim.clearance_field.clearance(pts)
    np.testing.assert_allclose(d, 0.1, atol=1e-12)
    np.testing.assert_array_equal(n, [[1, 0], [-1, 0], [0, 1], [0, -1]])
