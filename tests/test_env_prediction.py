"""PredictionWrapper: futures in the observation, causal online pool, online error, the oracle."""

import gymnasium as gym
import numpy as np
import pytest

import testbed.env  # noqa: F401  (registers the ids)
from env_scenes import CORRIDOR, GALLERY, GALLERY_SEAT, write_scene
from testbed import T_OBS, T_PRED
from testbed.config import ConfigError
from testbed.env import CrowdNavEnv, PredictionWrapper
from testbed.metrics import min_ade, min_fde
from testbed.predict import make_predictor


class Recorder:
    """A constant-velocity predictor that records what it is given."""

    def __init__(self):
        self.cv = make_predictor("cv")
        self.k = 1
        self.windows = []
        self.resets = 0

    def predict(self, past, mask):
        return self.cv.predict(past, mask)

    def observe(self, windows):
        self.windows.append(windows)

    def reset(self):
        self.resets += 1
        self.windows = []


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("scenes"), CORRIDOR)


@pytest.fixture(scope="module")
def gallery(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("scenes"), GALLERY)


def run(env, steps, seed=None, options=None):
    obs, info = env.reset(seed=seed, options=options)
    out = [(obs, info)]
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(np.zeros(2, np.float32))
        out.append((obs, info))
        if term or trunc:
            break
    return out


def test_futures_in_observation_and_space(corridor):
    env = PredictionWrapper(CrowdNavEnv(scene=corridor, robot_visible=False, n_max=8), make_predictor("cvm_s"))
    obs, info = env.reset(seed=0)
    assert obs["ped_future_pred"].shape == (8, 20, T_PRED, 2) and obs["ped_future_pred"].dtype == np.float32
    assert env.observation_space.contains(obs)
    empty = obs["ped_mask"].sum(1) == 0
    assert (obs["ped_future_pred"][empty] == 0).all()
    obs, *_ = env.step(np.zeros(2, np.float32))
    assert env.observation_space.contains(obs)


def test_pool_grows_causally_and_error_matches_brute_force(gallery):
    rec = Recorder()
    env = PredictionWrapper(CrowdNavEnv(scene=gallery, time_limit=40.0), rec)
    trace = run(env, 60, seed=4, options=GALLERY_SEAT)
    assert len(trace) > T_OBS + T_PRED + 5, "episode ended too early for the test"
    dets = [i["detections"] for _, i in trace]
    # every window: primary detected at all 21 steps at exactly the perceived positions; enters when complete
    total = 0
    T = T_OBS + T_PRED
    base = env._clock - (len(trace) - 1)  # clock of the reset step
    for w in rec.windows:
        total += len(w)
        assert w.traj.shape[1:] == (16, T, 2) and w.mask[:, 0].all()
        for j in range(len(w)):
            start = int(w.t0[j]) - base
            for k in range(T):
                f = dets[start + k]
                hit = np.flatnonzero(f.ids == w.primary_id[j])
                assert len(hit) == 1
                np.testing.assert_allclose(w.traj[j, 0, k], f.positions[hit[0]], atol=1e-5)
    assert total == trace[-1][1]["pool_windows_total"] > 0
    assert sum(i["pool_windows_added"] for _, i in trace) == total
    # brute-force online error of the prediction made at step s, scored at s + T_PRED
    s = 3
    obs_s, info_s = trace[s]
    pred = obs_s["ped_future_pred"].astype(np.float64)
    ade, fde = [], []
    for slot, pid in enumerate(info_s["ped_ids"]):
        if pid < 0 or not obs_s["ped_mask"][slot].any():
            continue
        gt = []
        for k in range(1, T_PRED + 1):
            f = dets[s + k]
            hit = np.flatnonzero(f.ids == pid)
            if not len(hit):
                break
            gt.append(f.positions[hit[0]])
        if len(gt) == T_PRED:
            ade.append(min_ade(pred[slot][None], np.array(gt)[None])[0])
            fde.append(min_fde(pred[slot][None], np.array(gt)[None])[0])
    scored = trace[s + T_PRED][1]
    assert scored["pred_scored"] == len(ade) > 0
    assert scored["pred_min_ade"] == pytest.approx(np.mean(ade), rel=1e-5)
    assert scored["pred_min_fde"] == pytest.approx(np.mean(fde), rel=1e-5)
    assert np.isnan(trace[T_PRED - 1][1]["pred_min_ade"])
    # the pool keeps growing across episodes unless told to reset
    second = run(env, 60, options=GALLERY_SEAT)
    assert len(second) == 61
    assert rec.resets == 0 and sum(len(w) for w in rec.windows) > total
    env2 = PredictionWrapper(env.env, rec, reset_pool_per_episode=True)
    env2.reset(seed=1)
    assert rec.resets == 1 and rec.windows == []


def test_oracle_gets_the_true_future(gallery, corridor):
    env = PredictionWrapper(gym.make("testbed/CrowdNav-invisible-v0", scene=gallery), make_predictor("oracle"))
    trace = run(env, 30, seed=2, options=GALLERY_SEAT)
    scored = [i["pred_min_ade"] for _, i in trace if i["pred_scored"] > 0]
    assert len(scored) > 5 and max(scored) < 1e-5  # no noise: the perceived future is the true one
    with pytest.raises(RuntimeError, match="privileged_future"):
        PredictionWrapper(CrowdNavEnv(scene=corridor), make_predictor("oracle")).reset(seed=0)


@pytest.mark.parametrize("future_steps", [T_PRED, 18])
def test_privileged_future_is_what_then_happens(gallery, future_steps):
    env = CrowdNavEnv(scene=gallery, robot_visible=False, privileged_future=True, future_steps=future_steps)
    trace = run(env, 20, seed=5, options=GALLERY_SEAT)
    assert len(trace) == 21
    _, info = trace[2]
    assert info["privileged_future"].shape[1] == future_steps
    for slot, pid in enumerate(info["ped_ids"]):
        for h in range(1, min(future_steps, len(trace) - 3) + 1):
            crowd = trace[2 + h][1]["privileged_crowd"]
            hit = np.flatnonzero(crowd.ids == pid)
            assert info["privileged_future_mask"][slot, h - 1] == (pid >= 0 and len(hit) == 1)
            if len(hit):
                np.testing.assert_allclose(info["privileged_future"][slot, h - 1], crowd.positions[hit[0]], atol=1e-5)


def test_a_longer_look_ahead_changes_neither_the_crowd_nor_the_oracle(gallery):
    """future_steps only runs the simulator further ahead: with the robot standing still, the same seed
    gives the same crowd and the same oracle predictions (the first T_PRED steps). (A moving robot's
    collision-free body then sits elsewhere in pymunk's space, which perturbs the crowd at float level,
    presumably through the order of pymunk's spatial index: 7e-5 m after 46 steps in one corridor
    episode. Pair look-ahead runs with look-ahead runs.)"""
    traces = [run(PredictionWrapper(CrowdNavEnv(scene=gallery, robot_visible=False, privileged_future=True,
                                                future_steps=f), make_predictor("oracle")),
                  12, seed=3, options=GALLERY_SEAT) for f in (T_PRED, 20)]
    for (obs_a, info_a), (obs_b, info_b) in zip(*traces):
        np.testing.assert_array_equal(info_a["privileged_crowd"].positions, info_b["privileged_crowd"].positions)
        np.testing.assert_array_equal(obs_a["ped_future_pred"], obs_b["ped_future_pred"])
        np.testing.assert_array_equal(info_a["privileged_future"], info_b["privileged_future"][:, :T_PRED])
    with pytest.raises(ConfigError, match="future_steps"):
        CrowdNavEnv(scene=gallery, robot_visible=False, privileged_future=True, future_steps=T_PRED - 1)
