"""The planners users compare against: ORCA through pyrvo and the PPO policy (safetensors weights)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from agents import make_agent
from testbed.env import CrowdNavEnv
from testbed.errors import UserError
from env_scenes import CORRIDOR, EMPTY_ROOM, write_scene

AROUND_PILLAR = {"start": [2.0, 4.0], "goal": [8.5, 3.0]}


def _run(env, agent, options=None, max_steps=150):
    obs, info = env.reset(seed=0, options=options)
    agent.reset(0)
    for _ in range(max_steps):
        a = agent.act(obs)
        assert env.action_space.contains(a)
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    return info


def test_orca_goes_around_the_pillar(tmp_path):
    pytest.importorskip("pyrvo", reason="optional extra: pip install 'crowd-testbed[orca]'")
    env = CrowdNavEnv(scene=write_scene(tmp_path, EMPTY_ROOM), time_limit=20.0)
    info = _run(env, make_agent("orca", env=env), AROUND_PILLAR)
    assert info["outcome"] == "success"


def test_orca_avoids_people_in_the_corridor(tmp_path):
    """With the robot visible (people reciprocate, as ORCA assumes) it collides in well under the blind goal
    seeker's share of 20 seeded encounters (measured: 6 against 15)."""
    pytest.importorskip("pyrvo")
    env = CrowdNavEnv(scene=write_scene(tmp_path, CORRIDOR), time_limit=30.0, robot_visible=True)
    collisions = {}
    for name in ("orca", "goal_seeker"):
        outcomes = []
        for seed in range(1, 21):
            agent = make_agent(name, env=env)
            obs, info = env.reset(seed=seed, options={"start": [3.5, 2.0], "goal": [10.5, 2.0]})
            for _ in range(100):
                obs, _, term, trunc, info = env.step(agent.act(obs))
                if term or trunc:
                    break
            outcomes.append(info["outcome"])
        collisions[name] = outcomes.count("collision")
    assert collisions["orca"] <= 0.6 * collisions["goal_seeker"], collisions


def test_orca_without_pyrvo_is_one_clear_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "pyrvo", None)  # import pyrvo now raises ImportError
    env = CrowdNavEnv(scene=write_scene(tmp_path, EMPTY_ROOM))
    with pytest.raises(UserError, match="pip install"):
        make_agent("orca", env=env)


def test_exported_policy_acts_like_the_sb3_policy(tmp_path):
    """The safetensors export + our forward pass reproduce SB3's deterministic action."""
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO

    from agents.learned import LearnedPolicy, path_frame_env_class, export_policy, feature_size, features

    torch.manual_seed(0)
    env = path_frame_env_class()(CrowdNavEnv(scene=write_scene(tmp_path, CORRIDOR), time_limit=10.0))
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs={"net_arch": [32, 32]}, seed=0,
                device="cpu")
    path = export_policy(model, tmp_path / "p.safetensors")
    assert path.stat().st_size < 2_000_000
    agent = LearnedPolicy(env.robot, env.map, checkpoint=path)
    obs, _ = env.env.reset(seed=1)
    x, R = features(obs, env.robot, env.map.field(np.asarray(obs["goal"], np.float64)))
    assert x.shape == (feature_size(),)
    sb3_action, _ = model.predict(x, deterministic=True)
    ours = agent.act(obs)
    want = R @ np.clip(sb3_action, -1, 1) * env.robot.v_max
    np.testing.assert_allclose(ours, want, atol=1e-5)


def test_shipped_policy_loads_and_drives(tmp_path):
    from agents.learned import DEFAULT_POLICY

    if not DEFAULT_POLICY.exists():
        pytest.skip("no shipped policy")
    assert DEFAULT_POLICY.stat().st_size < 2_000_000
    env = CrowdNavEnv(scene=write_scene(tmp_path, EMPTY_ROOM), time_limit=20.0)
    agent = make_agent("ppo", env=env)
    obs, _ = env.reset(seed=0, options=AROUND_PILLAR)
    a = agent.act(obs)
    assert a.shape == (2,) and np.isfinite(a).all()


def test_bad_policy_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file")
    env = CrowdNavEnv(scene=write_scene(tmp_path, EMPTY_ROOM))
    with pytest.raises(UserError, match="bad.safetensors"):
        make_agent("ppo", env=env, checkpoint=bad)
