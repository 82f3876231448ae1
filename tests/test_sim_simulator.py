"""Simulator end to end: no penetration, routes through doors, determinism, cap, Poisson arrivals,
recording, robot visibility."""

import dataclasses

import numpy as np
import pytest

from sim_scenes import DOOR_Y, door_scene, open_corridor
from testbed import OBS_DT
from testbed.scene import Flow
from testbed.sim import SimConfig, Simulator, exact_clearance


@pytest.fixture(scope="module")
def door_run():
    # Traffic both ways through the 1 m door (it jams at times, pressing people against the posts).
    scene = door_scene(rate=0.8, back_rate=0.3, initial=15)
    sim = Simulator(scene, seed=3)
    worst = 0.0
    for _ in range(150):  # 60 s
        s = sim.step()
        if len(s.ids):
            worst = max(worst, float((s.radii - exact_clearance(scene, s.positions)).max()))
    return scene, sim, worst


def test_no_pedestrian_inside_an_obstacle(door_run):
    _, _, worst_penetration = door_run
    assert worst_penetration < 0.02


def test_pedestrians_reach_the_far_side_through_the_door(door_run):
    scene, sim, _ = door_run
    assert sim.arrived >= 10
    tr = sim.tracks()
    both = tr.mask[:-1] & tr.mask[1:]
    x0, x1 = tr.positions[:-1, :, 0], tr.positions[1:, :, 0]
    crossing = both & (np.sign(x0 - 10) != np.sign(x1 - 10))
    assert crossing.sum() >= 10
    y_mid = 0.5 * (tr.positions[:-1, :, 1] + tr.positions[1:, :, 1])[crossing]
    assert np.all((y_mid > DOOR_Y[0]) & (y_mid < DOOR_Y[1]))


def test_tracks_at_observation_rate_with_stable_ids(door_run):
    _, sim, _ = door_run
    tr = sim.tracks()
    assert tr.dt == OBS_DT
    assert tr.num_steps == sim.steps + 1  # frame 0 is t = 0
    assert np.all(np.diff(tr.ids) > 0)
    assert tr.num_tracks == sim.spawned
    # each id is present over one contiguous interval (ids are never reused)
    for p in range(tr.num_tracks):
        on = np.flatnonzero(tr.mask[:, p])
        assert on.size and np.all(np.diff(on) == 1)
    # consecutive positions of one id are one step of walking apart, never a jump to someone else
    step = np.linalg.norm(np.diff(tr.positions, axis=0), axis=-1)[tr.mask[:-1] & tr.mask[1:]]
    assert step.max() < 2.5 * OBS_DT
    s = sim.state()
    np.testing.assert_allclose(tr.positions[-1][np.isin(tr.ids, s.ids)], s.positions[np.argsort(s.ids)])
    assert set(tr.meta) >= {"flow", "radius", "preferred_speed"}
    assert tr.meta["radius"].shape == (tr.num_tracks,)


def test_same_seed_bit_identical_other_seed_differs():
    scene = door_scene(rate=1.0, back_rate=0.5, initial=10)
    a = Simulator(scene, seed=7).run(20.0)
    b = Simulator(scene, seed=7).run(20.0)
    c = Simulator(scene, seed=8).run(20.0)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.mask, b.mask)
    assert np.array_equal(a.ids, b.ids)
    assert a.positions.shape != c.positions.shape or not np.array_equal(a.positions, c.positions)


def test_population_cap_is_respected_and_arrivals_wait():
    scene = door_scene(rate=5.0, cap=12)
    sim = Simulator(scene, seed=0)
    counts = [sim.step().ids.size for _ in range(40)]
    assert max(counts) <= 12
    assert max(counts) == 12
    assert len(sim.spawner.queue) > 0


def test_poisson_arrivals_match_rate():
    scene = door_scene(rate=2.0)
    sim = Simulator(scene, seed=1)
    sim.spawner.arrivals_until(500.0)
    n = len(sim.spawner.queue)
    assert abs(n - 1000) < 4 * np.sqrt(1000)
    times = np.array([a.time for a in sim.spawner.queue])
    gaps = np.diff(times)
    assert abs(gaps.mean() - 0.5) < 0.05 and abs(gaps.std() - 0.5) < 0.06  # exponential: mean = sd


def test_spawned_count_follows_rate_end_to_end():
    scene = open_corridor(rate=1.0, cap=500, source_height=5.0)
    sim = Simulator(scene, seed=2, config=SimConfig(record=False))
    for _ in range(100):  # 40 s
        sim.step()
    assert abs(sim.spawned - 40) < 4 * np.sqrt(40)


def _closest_approach(visible: bool):
    scene = open_corridor(rate=2.0, cap=1)
    sim = Simulator(scene, seed=0)
    sim.add_robot(radius=0.3, position=(8.0, 3.0), visible=visible)
    sim.set_robot_velocity((0.0, 0.0))
    closest = np.inf
    for _ in range(40):
        s = sim.step()
        if len(s.ids):
            closest = min(closest, float(np.min(np.linalg.norm(s.positions - s.robot_position, axis=1) - s.radii)) - 0.3)
    return closest, sim


def test_visible_robot_is_avoided_invisible_robot_is_not():
    seen, sim = _closest_approach(visible=True)
    unseen, _ = _closest_approach(visible=False)
    assert sim.arrived == 1 or sim.num_pedestrians == 1
    assert seen > 0.05  # kept away, no contact
    assert unseen < -0.1  # walked straight through the invisible robot


def test_robot_is_moved_by_velocity_and_pose_and_reports_clearance():
    scene = open_corridor(rate=0.0)
    sim = Simulator(scene, seed=0)
    sim.add_robot(radius=0.3, position=(5.0, 3.0))
    sim.set_robot_velocity((1.0, 0.0))
    sim.step()
    np.testing.assert_allclose(sim.state().robot_position, (5.0 + OBS_DT, 3.0), atol=1e-9)
    sim.set_robot_pose((2.0, 0.2))
    d_ped, d_obs = sim.robot_clearance()
    assert d_ped == np.inf
    assert d_obs == pytest.approx(-0.1, abs=0.03)


def test_config_from_dict_rejects_unknown_keys():
    cfg = SimConfig.from_dict({"substeps": 8, "social": {"ped_strength": 4.0}})
    assert cfg.substeps == 8 and cfg.social.ped_strength == 4.0
    with pytest.raises(ValueError, match=r"x.toml: sim.social: unknown setting 'bogus'"):
        SimConfig.from_dict({"social": {"bogus": 1}}, "x.toml")


def test_attractor_visitors_stand_there_then_continue():
    from testbed.scene import Attractor, Rectangle, Region

    base = open_corridor(rate=0.5, cap=30, source_height=4.0)
    kiosk = Region("kiosk", Rectangle((10.0, 5.0), (2.0, 1.0)))
    scene = dataclasses.replace(base, regions=base.regions + (kiosk,),
                                attractors=(Attractor("kiosk", "kiosk", 1.0, dwell_mean=3.0, dwell_std=0.0),))
    sim = Simulator(scene, seed=0)
    stood = set()
    for _ in range(150):
        s = sim.step()
        if s.standing.any():
            # on their spot in the kiosk region (they may still be walking there, or be nudged)
            assert np.all(np.abs(s.positions[s.standing] - (10.0, 5.0)) < (1.0 + 0.4, 0.5 + 0.4))
            stood.update(s.ids[s.standing].tolist())
    assert len(stood) >= 5
    tr = sim.tracks()
    arrived_ids = [i for i in stood if i not in sim.state().ids]
    assert sim.arrived >= 5 and len(arrived_ids) >= 3  # they went on to the sink afterwards
