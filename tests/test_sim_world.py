"""PhysicsWorld: batch row mapping, forces, static obstacle shapes."""

import numpy as np
import pymunk

from sim_scenes import door_scene
from testbed.sim.world import PhysicsWorld


def _per_body(world):
    pos = np.array([tuple(b.position) for b in world.bodies()]).reshape(-1, 2)
    vel = np.array([tuple(b.velocity) for b in world.bodies()]).reshape(-1, 2)
    return pos, vel


def test_batch_rows_match_per_body_reads_after_adds_and_removes():
    rng = np.random.default_rng(0)
    world = PhysicsWorld(door_scene())
    world.add(rng.uniform(1, 9, (30, 2)), rng.normal(size=(30, 2)), np.full(30, 0.2))
    kinematic = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    world.add_body(kinematic, pymunk.Circle(kinematic, 0.3))
    for round_ in range(5):
        pos, vel = world.read_state()
        ref_pos, ref_vel = _per_body(world)
        np.testing.assert_array_equal(pos, ref_pos)
        np.testing.assert_array_equal(vel, ref_vel)
        keep = world.remove(rng.choice(world.num_pedestrians, 4, replace=False))
        assert keep.sum() == world.num_pedestrians
        world.add(rng.uniform(11, 19, (3, 2)), rng.normal(size=(3, 2)), np.full(3, 0.25))
        world.step(0.1)
    pos, _ = world.read_state()
    np.testing.assert_array_equal(pos, _per_body(world)[0])


def test_forces_reach_the_right_bodies():
    world = PhysicsWorld(door_scene())
    world.add(np.array([[2.0, 2.0], [3.0, 8.0], [15.0, 3.0]]), np.zeros((3, 2)), np.full(3, 0.2))
    world.remove(np.array([0]))  # shuffles Chipmunk's order
    world.add(np.array([[16.0, 8.0]]), np.zeros((1, 2)), np.full(1, 0.2))
    forces = np.array([[80.0, 0.0], [0.0, -80.0], [-160.0, 0.0]])  # mass 80 kg -> 1, 1, 2 m/s^2
    world.write_forces(forces)
    world.step(0.1)
    _, vel = world.read_state()
    np.testing.assert_allclose(vel, forces / 80.0 * 0.1, atol=1e-12)
    world.step(0.1)  # forces are cleared by each step
    _, vel2 = world.read_state()
    np.testing.assert_allclose(vel2, vel, atol=1e-12)


def test_obstacles_stop_a_disc():
    world = PhysicsWorld(door_scene())
    world.add(np.array([[8.0, 2.0]]), np.array([[2.0, 0.0]]), np.array([0.25]))
    for _ in range(40):
        world.write_forces(np.array([[200.0, 0.0]]))  # keep pushing into the wall at x = 9.9
        world.step(0.1)
    pos, _ = world.read_state()
    assert pos[0, 0] < 9.9 - 0.25 + 0.02


def test_obstacle_field_matches_exact_distances():
    from testbed.sim.clearance import ClearanceField, exact_clearance

    scene = door_scene()
    field = ClearanceField(scene)
    pts = np.random.default_rng(1).uniform([0, 0], [20, 10], (2000, 2))
    d, n = field.clearance(pts)
    ref = exact_clearance(scene, pts)
    near = ref < field.exact_within - 0.05
    np.testing.assert_allclose(d[near], ref[near], atol=1e-9)  # exact where it matters
    assert np.abs(d[~near] - ref[~near]).max() < 0.05  # grid accuracy farther out
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    # the normal points away from the obstacle: stepping along it increases the exact clearance
    assert np.mean(exact_clearance(scene, pts + 0.02 * n) > ref) > 0.99
