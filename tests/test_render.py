"""The Gymnasium render modes: "rgb_array" (one image per step, RecordVideo writes an mp4) and "human"
(a live viser view); the env checker passes with each."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest

import testbed.env  # noqa: F401  (registers the ids)
from agents import make_agent, make_agent_predictor
from testbed.env import CrowdNavEnv, PredictionWrapper
from testbed.viz.live import RGB_SIZE
from env_scenes import CORRIDOR, write_scene


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("render"), CORRIDOR)


def test_metadata_declares_both_modes_and_rejects_others(corridor):
    assert set(CrowdNavEnv.metadata["render_modes"]) == {"human", "rgb_array"}
    with pytest.raises(ValueError, match="render_mode"):
        CrowdNavEnv(scene=corridor, render_mode="ascii")


@pytest.mark.parametrize("mode", ["rgb_array", "human"])
def test_env_checker_passes_with_each_render_mode(corridor, mode):
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("testbed/CrowdNav-v0", scene=corridor, warmup=1.0, render_mode=mode, viewer_port=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_rgb_array_is_one_uint8_image_per_step_with_the_overlays(corridor):
    env = PredictionWrapper(CrowdNavEnv(scene=corridor, warmup=1.0, render_mode="rgb_array"),
                            make_agent_predictor("mpc_cv"))
    agent = make_agent("mpc_cv", env=env)
    obs, _ = env.reset(seed=0)
    first = env.render()
    assert first.shape == (*RGB_SIZE, 3) and first.dtype == np.uint8
    assert "predictions" in env.unwrapped._render_overlay
    obs, *_ = env.step(agent.act(obs))
    env.unwrapped.set_render_overlay(plan=agent.plan)
    second = env.render()
    assert second.shape == first.shape and not np.array_equal(first, second)  # people moved, plan drawn
    env.close()


def test_record_video_writes_an_mp4(corridor, tmp_path):
    pytest.importorskip("moviepy", reason="RecordVideo needs moviepy (pip install 'crowd-testbed[video]')")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gymnasium.make("testbed/CrowdNav-v0", scene=corridor, warmup=1.0, time_limit=3.0,
                                     render_mode="rgb_array"), str(tmp_path / "videos"), episode_trigger=lambda e: True,
                      disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.zeros(2, np.float32))
        done = term or trunc
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_human_mode_serves_a_live_view_that_follows_the_episode(corridor):
    env = PredictionWrapper(CrowdNavEnv(scene=corridor, warmup=1.0, render_mode="human", viewer_port=0),
                            make_agent_predictor("mpc_cv"))
    agent = make_agent("mpc_cv", env=env)
    obs, info = env.reset(seed=0)
    base = env.unwrapped
    assert base.viewer_url.startswith("http://127.0.0.1:")
    for _ in range(3):
        obs, _, term, trunc, info = env.step(agent.act(obs))
        base.set_render_overlay(plan=agent.plan)
    viewer = base._renderer.viewer
    assert viewer.frame.step == info["step"] == 3
    assert viewer.frame.predictions is not None and viewer.frame.plan is not None
    np.testing.assert_allclose(viewer.frame.robot_position, info["robot_position"])
    env.close()
    assert base._renderer is None
