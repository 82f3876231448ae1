"""``testbed demo --headless``: one closed-loop episode, its metrics, a readable recording."""

from __future__ import annotations

import numpy as np

from testbed.cli import main
from testbed.data.recording_reader import read_recording


def test_headless_demo_writes_a_recording_with_plan_and_predictions(tmp_path, capsys, monkeypatch):
    import testbed.predict.trajicl.predictor as trajicl_predictor

    # no shipped checkpoint: the demo says so and falls back to the constant-velocity planner
    monkeypatch.setattr(trajicl_predictor, "DEFAULT_CHECKPOINT", tmp_path / "missing.safetensors")
    assert main(["demo", "--headless", "--out", str(tmp_path), "--pool-warmup", "10"]) == 0
    out = capsys.readouterr().out
    assert "no TrajICL checkpoint" in out and "mpc_cv" in out
    assert "outcome:" in out and "min_clearance" in out and "viewer at" not in out
    rec = read_recording(tmp_path / "episode.npz")
    assert {"robot", "plan", "predictions"} <= set(rec.layers)
    assert rec.outcome in ("success", "collision", "timeout") and rec.outcome in out
    assert rec.info["agent"] == "mpc_cv"
    frame = rec.frame(1)
    assert frame.plan is not None and frame.plan.shape[1] == 2
    np.testing.assert_allclose(frame.plan[0], frame.robot_position, atol=1e-6)  # the plan starts where the robot is
    assert frame.predictions.modes.shape[1:] == (1, 12, 2)
    assert np.isfinite(rec.metric("goal_distance")).all()


def test_demo_rejects_a_missing_checkpoint_and_unknown_agent(tmp_path, capsys):
    assert main(["demo", "--headless", "--checkpoint", str(tmp_path / "nope.safetensors"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["demo", "--headless", "--agent", "nope", "--out", str(tmp_path)]) == 2


def test_live_demo_serves_the_running_episode(tmp_path, capsys):
    from env_scenes import CORRIDOR, write_scene

    scene = write_scene(tmp_path, CORRIDOR)
    assert main(["demo", "--live", "--headless", "--scene", scene, "--agent", "mpc_cv", "--port", "0",
                 "--pool-warmup", "0", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "live view at http://127.0.0.1:" in out and "outcome:" in out
    assert read_recording(tmp_path / "episode.npz").num_steps >= 2
