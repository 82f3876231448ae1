"""CrowdNavEnv: Gymnasium contract, registered ids, seeding, actions, episode ends, rewards."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import testbed.env
from env_scenes import CORRIDOR, EMPTY_ROOM, write_scene
from testbed.env import CrowdNavEnv
from testbed.env.crowd_nav import swept_clearance
from testbed.env.perception import PeopleFrame


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("scenes"), EMPTY_ROOM)


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("scenes"), CORRIDOR)


def test_import_registers_ids_and_make_works():
    assert set(testbed.env.ENV_IDS) <= set(gym.registry)
    env = gym.make("testbed/CrowdNav-v0")
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert isinstance(env.unwrapped, CrowdNavEnv)


@pytest.mark.parametrize("kinematics", ["holonomic", "unicycle"])
def test_gymnasium_env_checker_passes(corridor, kinematics):
    check_env(CrowdNavEnv(scene=corridor, kinematics=kinematics, min_goal_distance=3, max_goal_distance=8),
              skip_render_check=True)


def test_observation_contract(corridor):
    env = CrowdNavEnv(scene=corridor, min_goal_distance=3, max_goal_distance=8, n_max=6)
    obs, info = env.reset(seed=3)
    for _ in range(5):
        obs, _, term, trunc, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert all(v.dtype == np.float32 for v in obs.values())
        assert not any("future" in k or "privileged" in k for k in obs)
        mask = obs["ped_mask"] > 0.5
        assert set(np.unique(obs["ped_mask"])) <= {0.0, 1.0}
        assert (obs["ped_past"][~mask] == 0).all()
        ids = info["ped_ids"]
        filled = mask.any(1)
        assert ((ids >= 0) == filled).all() and filled[: filled.sum()].all()  # filled slots first
        assert (obs["ped_radius"][~filled] == 0).all() and (obs["ped_radius"][filled] >= 0.2).all()
        # slots nearest first by the latest detection, which is a detection of the same id
        last = mask.shape[1] - 1 - np.argmax(mask[:, ::-1], axis=1)
        latest = obs["ped_past"][np.arange(len(ids)), last][filled]
        d = np.linalg.norm(latest - obs["robot_position"], axis=1)
        assert np.all(np.diff(d) >= -1e-5)
        now = mask[:, -1]
        det = dict(zip(info["detections"].ids.tolist(), info["detections"].positions))
        for slot in np.flatnonzero(now):
            np.testing.assert_allclose(obs["ped_past"][slot, -1], det[int(ids[slot])], atol=1e-5)
        assert info["privileged_crowd"].positions.shape == (info["num_present"], 2)
        if term or trunc:
            break


def test_bad_actions_raise_and_out_of_range_is_clipped(room):
    env = CrowdNavEnv(scene=room, v_max=1.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step([0.0, 0.0])
    env.reset(seed=0, options={"start": [2.0, 2.0], "goal": [2.0, 7.0]})
    for bad, match in (([np.nan, 0.0], "finite"), ([0.0, 0.0, 0.0], r"shape \(2,\)"), ("ab", "2 numbers"),
                       ([[1.0, 0.0]], r"shape \(2,\)")):
        with pytest.raises(ValueError, match=match):
            env.step(bad)
    obs, *_ = env.step([10.0, 0.0])  # clipped to the box, then to speed v_max
    np.testing.assert_allclose(obs["robot_velocity"], [1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(obs["robot_position"], [2.4, 2.0], atol=1e-5)
    obs, *_ = env.step([1.0, 1.0])
    assert np.linalg.norm(obs["robot_velocity"]) == pytest.approx(1.0, abs=1e-6)


def test_unicycle_follows_the_arc(room):
    env = CrowdNavEnv(scene=room, kinematics="unicycle", v_max=1.0, omega_max=1.0)
    obs, _ = env.reset(seed=0, options={"start": [2.0, 2.0], "goal": [9.0, 2.0]})
    assert obs["robot_heading"][0] == pytest.approx(0.0, abs=1e-6)
    x, th = np.array([2.0, 2.0]), 0.0
    for _ in range(6):  # brute force: integrate the unicycle with tiny steps
        obs, *_ = env.step([1.0, 5.0])  # omega clipped to 1 rad/s
        for _ in range(4000):
            x = x + 1.0 * np.array([np.cos(th), np.sin(th)]) * (0.4 / 4000)
            th += 1.0 * 0.4 / 4000
        np.testing.assert_allclose(obs["robot_position"], x, atol=1e-3)
        assert obs["robot_heading"][0] == pytest.approx(np.angle(np.exp(1j * th)), abs=1e-5)
    obs, *_ = env.step([-1.0, 0.0])  # no reversing: v clipped to 0
    np.testing.assert_allclose(obs["robot_velocity"], 0.0, atol=1e-7)


def test_success_reward_and_progress(room):
    env = CrowdNavEnv(scene=room, goal_radius=0.3)
    obs, info = env.reset(seed=0, options={"start": [1.0, 1.0], "goal": [3.0, 1.0]})
    assert info["shortest_path_length"] == pytest.approx(2.0)
    total, steps = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step([1.0, 0.0])
        total, steps = total + r, steps + 1
        if term or trunc:
            break
    assert term and not trunc and info["outcome"] == "success" and steps == 5  # 1.0 + 0.4 * 5 = 3.0 >= 2.7
    # progress telescopes: 0.1 * (phi(start) - phi(end)) with phi the geodesic distance
    assert info["reward_terminal"] == 1.0
    assert total == pytest.approx(1.0 + 0.1 * (2.0 - 0.0), abs=0.02)
    with pytest.raises(RuntimeError, match="ended"):
        env.step([0.0, 0.0])


def test_success_checked_along_the_motion(room):
    env = CrowdNavEnv(scene=room, v_max=3.0, goal_radius=0.2)
    env.reset(seed=0, options={"start": [1.0, 1.0], "goal": [1.6, 1.0]})
    _, _, term, _, info = env.step([3.0, 0.0])  # passes the goal (ends at 2.2) within the step
    assert term and info["outcome"] == "success"


def test_obstacle_collision_inside_the_step(room):
    env = CrowdNavEnv(scene=room, v_max=8.0)
    env.reset(seed=0, options={"start": [3.2, 4.0], "goal": [7.0, 2.0]})
    obs, r, term, trunc, info = env.step([8.0, 0.0])  # 3.2 -> 6.4 through the pillar at 5 (r 0.5)
    assert np.linalg.norm(obs["robot_position"] - [5.0, 4.0]) - 0.8 > 0.5  # clear at both ends
    assert term and info["outcome"] == "collision" and info["collision_kind"] == "obstacle"
    assert info["clearance_obstacle"] == pytest.approx(-0.3)
    assert info["reward_terminal"] == -0.25 and r == pytest.approx(-0.25 + info["reward_progress"])
    env.reset(seed=0, options={"start": [0.5, 4.0], "goal": [7.0, 2.0]})
    _, _, term, _, info = env.step([-8.0, 0.0])  # through the bounds' west wall
    assert term and info["collision_kind"] == "obstacle"


def test_human_collision_with_invisible_robot(corridor):
    env = CrowdNavEnv(scene=corridor, robot_visible=False, min_goal_distance=1, max_goal_distance=4,
                      time_limit=60.0)
    env.reset(seed=1)
    for _ in range(150):  # people walk through the invisible robot standing in the corridor
        _, r, term, trunc, info = env.step([0.0, 0.0])
        if term or trunc:
            break
    assert term and info["outcome"] == "collision" and info["collision_kind"] == "human"
    assert info["reward_terminal"] == -0.25
    pos, rad = info["privileged_crowd"].positions, info["privileged_crowd"].radii
    end = np.min(np.linalg.norm(pos - info["robot_position"], axis=1) - rad - 0.3)
    assert info["clearance_human"] <= end + 1e-12 and info["clearance_human"] < 0


def test_swept_clearance_matches_dense_sampling():
    rng = np.random.default_rng(0)
    for _ in range(20):
        radii = np.array([0.25, 0.2, 0.3])
        c0 = PeopleFrame(np.array([1, 2, 5]), rng.uniform(0, 3, (3, 2)), radii)
        c1 = PeopleFrame(np.array([2, 5, 7]), rng.uniform(0, 3, (3, 2)), radii)
        r0, r1 = rng.uniform(0, 3, 2), rng.uniform(0, 3, 2)
        t = np.linspace(0, 1, 20001)[:, None]
        robot = r0 + t * (r1 - r0)
        best = np.inf
        for j0, j1 in ((1, 0), (2, 1)):  # ids 2 and 5 present at both ends
            p = c0.positions[j0] + t * (c1.positions[j1] - c0.positions[j0])
            best = min(best, np.min(np.linalg.norm(p - robot, axis=1)) - c1.radii[j1])
        best = min(best, np.linalg.norm(c1.positions[2] - r1) - c1.radii[2])  # id 7 appeared
        assert swept_clearance(r0, r1, 0.3, c0, c1) == pytest.approx(best - 0.3, abs=1e-6)


def test_time_limit_truncates(room):
    env = CrowdNavEnv(scene=room, time_limit=2.0)
    env.reset(seed=0, options={"start": [1.0, 1.0], "goal": [3.0, 6.0]})
    for k in range(1, 10):
        _, _, term, trunc, info = env.step([0.0, 0.0])
        if term or trunc:
            break
    assert k == 5 and trunc and not term and info["outcome"] == "timeout"


def test_discomfort_penalty(corridor):
    env = CrowdNavEnv(scene=corridor, robot_visible=False, min_goal_distance=1, max_goal_distance=4)
    env.reset(seed=1)
    seen = False
    for _ in range(150):
        _, r, term, trunc, info = env.step([0.0, 0.0])
        c = info["clearance_human"]
        if 0 <= c < 0.2:
            seen = True
            assert info["discomfort"] and info["reward_discomfort"] == pytest.approx(0.5 * (c - 0.2) * 0.4)
        elif c >= 0.2:
            assert info["reward_discomfort"] == 0.0 and not info["discomfort"]
        if term or trunc:
            break
    assert seen


def test_start_and_goal_sampler(corridor):
    env = CrowdNavEnv(scene=corridor, min_goal_distance=4, max_goal_distance=9)
    for seed in range(5):
        _, info = env.reset(seed=seed)
        s, g = info["start"], info["goal"]
        assert 4 - 0.2 <= np.linalg.norm(g - s) <= 9 + 0.2
        assert (env.static_map.clearance(np.stack([s, g])) >= 0.3 + 0.1 - 1e-9).all()
        pos, rad = info["privileged_crowd"].positions, info["privileged_crowd"].radii
        if len(pos):
            assert np.min(np.linalg.norm(pos - s, axis=1) - rad - 0.3) >= 0.5
        assert info["shortest_path_length"] >= np.linalg.norm(g - s) - 1e-9


@pytest.mark.parametrize("env_id", sorted(testbed.env.ENV_IDS))
def test_seeding_reproduces_every_registered_id(env_id):
    def roll(seed):
        env = gym.make(env_id)
        env.action_space.seed(seed)
        obs, info = env.reset(seed=seed)
        out = [obs]
        rewards = []
        for _ in range(8):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            out.append(obs)
            rewards.append(r)
            if term or trunc:
                obs, info = env.reset()
                out.append(obs)
        return out, rewards

    a, ra = roll(7)
    b, rb = roll(7)
    assert ra == rb and len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
    c, _ = roll(8)
    assert not all(np.array_equal(x["robot_position"], y["robot_position"]) for x, y in zip(a, c))


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec(mode):
    envs = gym.make_vec("testbed/CrowdNav-v0", num_envs=2, vectorization_mode=mode)
    try:
        obs, info = envs.reset(seed=[0, 1])
        assert obs["ped_past"].shape == (2, 16, 9, 2)
        for _ in range(3):
            obs, r, term, trunc, info = envs.step(envs.action_space.sample())
            assert r.shape == (2,) and obs["goal"].shape == (2, 2)
        assert not np.array_equal(obs["robot_position"][0], obs["robot_position"][1])
    finally:
        envs.close()


def test_config_errors():
    with pytest.raises(ValueError, match="kinematics"):
        CrowdNavEnv(kinematics="diff")
    with pytest.raises(ValueError, match="unknown argument 'speed'"):
        CrowdNavEnv(speed=1.0)
    with pytest.raises(ValueError, match="robot_visible=False"):
        CrowdNavEnv(privileged_future=True)


def test_recorded_episode_metrics(room):
    env = testbed.env.RecordNavMetrics(CrowdNavEnv(scene=room))
    obs, info = env.reset(seed=0, options={"start": [1.0, 1.0], "goal": [3.0, 1.0]})
    while True:
        obs, _, term, trunc, info = env.step([1.0, 0.0])
        if term or trunc:
            break
    m = info["nav_metrics"]
    assert m == env.metrics()
    assert m.outcome == "success" and m.steps == 5 and m.time_to_goal == pytest.approx(2.0)
    assert m.path_length == pytest.approx(2.0) and m.spl == pytest.approx(1.0)
    assert m.min_obstacle_clearance == pytest.approx(0.7)  # 1 m from the walls, robot radius 0.3


def test_density_scales_the_crowd(corridor):
    sparse = CrowdNavEnv(scene=corridor, density=0.5)
    dense = CrowdNavEnv(scene=corridor, density=2.0)
    assert dense.scene.flows[0].rate == pytest.approx(4 * sparse.scene.flows[0].rate)
    assert dense.scene.sim.initial_population > sparse.scene.sim.initial_population


def test_avoid_sources_keeps_start_and_goal_off_the_spawn_regions(corridor):
    """The corridor spawns people in x < 1.4 (west) and x > 12.6 (east); a robot of radius 0.3 m
    started or sent there would be spawned onto. With avoid_sources no start or goal disc touches them."""
    def ends(**kw):
        env = CrowdNavEnv(scene=corridor, min_goal_distance=2.0, max_goal_distance=12.0, warmup=0.0, **kw)
        out = []
        for seed in range(60):
            _, info = env.reset(seed=seed)
            out += [info["start"][0], info["goal"][0]]
        return np.array(out)

    r = 0.3  # the robot's default radius
    x = ends()
    assert ((x < 1.4 + r) | (x > 12.6 - r)).any()  # the default draws some inside: the test can fail
    x = ends(avoid_sources=True)
    assert ((x >= 1.4 + r) & (x <= 12.6 - r)).all(), x.min()
