"""Stable-Baselines3 as a client: its env checker passes and PPO trains on the Dict observation
(MultiInputPolicy, no adapter). Skipped without SB3 (``pip install stable-baselines3``)."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest

import testbed.env  # noqa: F401  (registers the ids)
from env_scenes import CORRIDOR, write_scene

sb3 = pytest.importorskip("stable_baselines3", reason="optional extra: pip install stable-baselines3")


@pytest.mark.parametrize("env_id", ["testbed/CrowdNav-v0", "testbed/CrowdNav-unicycle-v0"])
def test_sb3_env_checker_passes(env_id, tmp_path):
    from stable_baselines3.common.env_checker import check_env

    env = gymnasium.make(env_id, scene=write_scene(tmp_path, CORRIDOR), warmup=1.0).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # e.g. "asymmetric action space" advice for the unicycle
        check_env(env, warn=True)


@pytest.fixture
def one_torch_thread():
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny per-step batches: thread hand-offs would dominate
    yield
    torch.set_num_threads(before)


def test_ppo_trains_a_few_thousand_steps(tmp_path, one_torch_thread):
    from stable_baselines3 import PPO

    env = gymnasium.make("testbed/CrowdNav-v0", scene=write_scene(tmp_path, CORRIDOR), time_limit=8.0, warmup=1.0,
                         min_goal_distance=3.0, max_goal_distance=8.0)
    model = PPO("MultiInputPolicy", env, n_steps=1024, batch_size=256, n_epochs=1, seed=0, device="cpu", verbose=0)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=2048)
    assert model.num_timesteps >= 2048
    assert any(not np.allclose(a.numpy(), b.detach().numpy()) for a, b in zip(before, model.policy.parameters()))
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))
