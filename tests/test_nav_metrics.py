"""Navigation metrics against brute-force loops and hand-computed values."""

import math

import numpy as np
import pytest

from testbed.metrics import (NavEpisode, NavEpisodeMetrics, aggregate_navigation, classify_outcome, heading_change, mean_jerk,
                             navigation_metrics, path_length, prediction_intrusion, robot_clearance, wilson_interval)


def episode(rng, T=30, P=5):
    robot = np.cumsum(rng.normal(0, 0.3, (T + 1, 2)), axis=0)
    peds = robot[:, None] + rng.normal(0, 1.5, (T + 1, P, 2))
    mask = rng.random((T + 1, P)) < 0.8
    radii = rng.uniform(0.2, 0.3, P)
    return robot, peds, mask, radii


def brute_clearance(robot, peds, mask, radii, rr):
    out = []
    for t in range(len(robot)):
        best = math.inf
        for j in range(peds.shape[1]):
            if mask[t, j]:
                best = min(best, math.dist(robot[t], peds[t, j]) - radii[j] - rr)
        out.append(best)
    return np.array(out)


def test_clearance_intrusion_and_frequencies_against_loops():
    rng = np.random.default_rng(0)
    robot, peds, mask, radii = episode(rng)
    c = brute_clearance(robot, peds, mask, radii, 0.3)
    np.testing.assert_allclose(robot_clearance(robot, 0.3, peds, mask, radii), c)
    H = 4
    intr = []
    for t in range(len(robot)):
        hit = False
        for h in range(1, H + 1):
            if t + h >= len(robot):
                break
            for j in range(peds.shape[1]):
                if mask[t + h, j] and math.dist(robot[t], peds[t + h, j]) - radii[j] - 0.3 < 0:
                    hit = True
        intr.append(hit)
    np.testing.assert_array_equal(prediction_intrusion(robot, 0.3, peds, mask, radii, horizon=H), intr)
    goal = robot[-1] + [50.0, 0.0]
    m = navigation_metrics(NavEpisode(robot, peds, mask, radii, goal, robot_radius=0.3, goal_radius=0.3,
                                      outcome="timeout"), horizon=H)
    assert m.discomfort == pytest.approx(np.mean(c[1:] < 0.2))
    assert m.intrusion_intimate == pytest.approx(np.mean(c[1:] < 0.45))
    assert m.intrusion_personal == pytest.approx(np.mean(c[1:] < 1.2))
    assert m.prediction_intrusion == pytest.approx(np.mean(intr[1:]))
    assert m.min_clearance == pytest.approx(c.min())
    assert np.isnan(m.time_to_goal) and np.isnan(m.path_efficiency) and m.spl == 0.0


def test_path_jerk_heading_against_loops():
    rng = np.random.default_rng(1)
    robot = np.cumsum(rng.normal(0, 0.3, (20, 2)), axis=0)
    robot[7] = robot[6]  # a stop: no heading for that step
    dt = 0.4
    assert path_length(robot) == pytest.approx(sum(math.dist(robot[i], robot[i + 1]) for i in range(19)))
    jerks = []
    for i in range(17):
        j = (robot[i + 3] - 3 * robot[i + 2] + 3 * robot[i + 1] - robot[i]) / dt**3
        jerks.append(math.hypot(*j))
    assert mean_jerk(robot, dt) == pytest.approx(np.mean(jerks))
    heads = [math.atan2(*(robot[i + 1] - robot[i])[::-1]) for i in range(19)
             if math.dist(robot[i + 1], robot[i]) / dt > 0.05]
    total = 0.0
    for a, b in zip(heads, heads[1:]):
        d = (b - a + math.pi) % (2 * math.pi) - math.pi
        total += abs(d)
    assert heading_change(robot, dt) == pytest.approx(total)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], float)
    assert heading_change(square) == pytest.approx(3 * math.pi / 2)
    assert np.isnan(mean_jerk(square[:3]))


def test_outcomes_time_to_goal_and_spl():
    robot = np.stack([np.linspace(0, 4, 11), np.zeros(11)], 1)  # 0.4 m per step to (4, 0)
    none = np.zeros((11, 0, 2))
    m = navigation_metrics(NavEpisode(robot, none, None, np.zeros(0), [4.0, 0.0], robot_radius=0.3, goal_radius=0.3))
    assert m.outcome == "success" and m.steps == 10
    assert m.time_to_goal == pytest.approx(10 * 0.4)  # at 3.6 m the distance is 0.4 > 0.3
    assert m.path_efficiency == pytest.approx(1.0) and m.spl == pytest.approx(1.0)
    assert m.min_clearance == math.inf
    detour = np.concatenate([robot[:1], [[2.0, 1.5]], robot[-1:]])
    m = navigation_metrics(NavEpisode(detour, np.zeros((3, 0, 2)), None, np.zeros(0), [4.0, 0.0], robot_radius=0.3,
                                      goal_radius=0.3, shortest_length=4.0))
    assert m.spl == pytest.approx(4.0 / 5.0) and m.path_efficiency == pytest.approx(0.8)
    peds = np.zeros((11, 1, 2)) + [2.0, 0.0]  # someone standing on the path: collision at t = 4
    m = navigation_metrics(NavEpisode(robot, peds, None, [0.25], [4.0, 0.0], robot_radius=0.3, goal_radius=0.3))
    assert m.outcome == "collision" and m.collision_kind == "human" and m.spl == 0.0
    obs = np.full(11, 1.0)
    obs[2] = -0.1
    m = navigation_metrics(NavEpisode(robot, none, None, np.zeros(0), [4.0, 0.0], robot_radius=0.3, goal_radius=0.3,
                                      obstacle_clearance=obs))
    assert m.outcome == "collision" and m.collision_kind == "obstacle"
    assert classify_outcome([0, 0, 1], [0, 0, 1]) == ("collision", 2)
    assert classify_outcome([0, 0, 1], [0, 1, 1]) == ("success", 1)
    assert classify_outcome([0, 0], [0, 0]) == ("timeout", -1)
    frozen = np.zeros((40, 2))
    m = navigation_metrics(NavEpisode(frozen, np.zeros((40, 0, 2)), None, np.zeros(0), [5.0, 0.0], robot_radius=0.3,
                                      goal_radius=0.3))
    assert m.outcome == "timeout" and m.stalled


def test_wilson_interval_against_the_score_test():
    z = 1.96
    for k, n in ((0, 10), (3, 10), (10, 10), (17, 100), (1, 3)):
        p = np.linspace(0, 1, 200001)
        inside = np.abs(k / n - p) <= z * np.sqrt(p * (1 - p) / n)
        lo, hi = wilson_interval(k, n, z)
        assert lo == pytest.approx(p[inside].min(), abs=1e-5) and hi == pytest.approx(p[inside].max(), abs=1e-5)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(4, 3)


def test_aggregate_rates_sum_to_one_and_means():
    rng = np.random.default_rng(3)
    eps = []
    for i in range(12):
        robot, peds, mask, radii = episode(rng, T=10)
        outcome = ("success", "collision", "timeout")[i % 3]
        eps.append(navigation_metrics(NavEpisode(robot, peds, mask, radii, robot[-1], robot_radius=0.3, goal_radius=0.3,
                                                 outcome=outcome,
                                                 collision_kind="human" if outcome == "collision" else None)))
    agg = aggregate_navigation(eps)
    assert agg["success"] + agg["collision"] + agg["timeout"] == pytest.approx(1.0)
    assert agg["collision_human"] == agg["collision"] == pytest.approx(1 / 3)
    assert agg["success_lo"] < 1 / 3 < agg["success_hi"]
    assert agg["time_to_goal"] == pytest.approx(np.mean([e.time_to_goal for e in eps if e.outcome == "success"]))
    assert agg["discomfort"] == pytest.approx(np.mean([e.discomfort for e in eps]))
    assert isinstance(eps[0], NavEpisodeMetrics) and set(eps[0].to_dict()) >= {"spl", "jerk"}
