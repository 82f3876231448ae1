"""Projection of discs out of obstacles: whoever a substep leaves inside a wall is put back on its
surface, so no body is ever recorded inside an obstacle, even under crowd pressure."""

import numpy as np
import pytest

from sim_scenes import door_scene
from testbed.scene import Bounds, Flow, Rectangle, Region, Scene, PopulationLimits
from testbed.sim import SimConfig, Simulator, exact_clearance
from testbed.sim.world import PhysicsWorld

WALL_FACE = 5.0  # x of the west face of the wall in :func:`_wall_scene` [m]


def _wall_scene() -> Scene:
    """10 x 6 m room, a 0.2 m thick wall x in [5, 5.2], y in [0, 4]; one person walking west to east."""
    return Scene("wall", Bounds(0, 0, 10, 6), (Rectangle((WALL_FACE + 0.1, 2.0), (0.2, 4.0)),),
                 (Region("west", Rectangle((1, 3), (1, 4))), Region("east", Rectangle((9, 3), (1, 4)))),
                 (Flow("w2e", "west", "east", 1e-4),), sim=PopulationLimits(max_population=5, initial_population=1))


@pytest.mark.parametrize("substeps", [1, 4])
def test_disc_pushed_into_a_wall_ends_outside_within_one_step(substeps):
    # One substep per step is the hard case: the engine moves the disc further in with its velocity
    # and only then computes the contact (without the projection it ends 10 cm inside).
    scene = _wall_scene()
    sim = Simulator(scene, seed=0, config=SimConfig(substeps=substeps))
    r = float(sim.agents.radius[0])
    inside = np.array([[WALL_FACE - r + 0.08, 2.0]])  # 8 cm into the wall
    sim.world.move(np.array([0]), inside, np.array([[1.3, 0.0]]))  # still walking into it
    s = sim.step()
    assert exact_clearance(scene, s.positions)[0] >= r
    if substeps == 1:  # projected at the end of this very step: on the surface, not moving into it
        assert exact_clearance(scene, s.positions)[0] == pytest.approx(r, abs=0.005)
        assert s.velocities[0, 0] <= 1e-9


def test_crowd_pressing_at_a_door_never_pushes_anyone_into_the_posts():
    # 120 people queueing at a 1 m door (arrivals far above its capacity): without the projection
    # the soft contacts let the crowd press people 2.5-8 cm into the door posts within 40 s.
    scene = door_scene(rate=4.0, cap=120, initial=60)
    sim = Simulator(scene, seed=1)
    worst = -np.inf
    for _ in range(100):
        s = sim.step()
        worst = max(worst, float((s.radii - exact_clearance(scene, s.positions)).max()))
    assert sim.num_pedestrians == 120  # the queue is full: the pressure is there
    assert worst <= 0.0


def test_world_move_sets_only_the_given_slots():
    world = PhysicsWorld(_wall_scene())
    pos = np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])
    vel = np.array([[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])
    world.add(pos, vel, np.full(3, 0.25))
    world.remove(np.array([0]))  # slots 0, 1 are now the old 2, 1 (the last moved into the hole)
    p0, v0 = world.read_state()
    world.move(np.array([1]), np.array([[4.0, 4.0]]), np.array([[0.0, -1.0]]))
    p1, v1 = world.read_state()
    np.testing.assert_array_equal(p1[1], [4.0, 4.0])
    np.testing.assert_array_equal(v1[1], [0.0, -1.0])
    np.testing.assert_array_equal(p1[0], p0[0])
    np.testing.assert_array_equal(v1[0], v0[0])
    world.invalidate()  # what the bodies themselves say, read again
    p2, v2 = world.read_state()
    np.testing.assert_array_equal(p2, p1)
    np.testing.assert_array_equal(v2, v1)
    bodies = world.bodies()
    assert tuple(bodies[1].position) == (4.0, 4.0)
    assert tuple(world.space.static_body.position) == (0.0, 0.0)
