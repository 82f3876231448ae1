"""Short recorded episodes with every layer, for the recording, viewer and browser tests.

:func:`record_episode` runs the real simulator with a robot that drives straight at its goal, predicts
every pedestrian with the CVM-S baseline from its observed past, and, as in-context "examples" for
each pedestrian, the latest windows of up to four other pedestrians ranked by how close their start
is (a stand-in for the predictor's selection, which is not what is tested here). Online minADE/minFDE
are scored once a prediction's future has been observed, as in the closed loop.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from testbed import K_MODES, T_OBS, T_PRED
from testbed.predict.baselines import CVMS
from testbed.scene import Bounds, Circle, Flow, Rectangle, Region, Scene, PopulationLimits, Wall
from testbed.sim import Simulator
from testbed.data.recording import EpisodeWriter, InContextExamples, Predictions, RobotSpec

ROBOT_START = (2.0, 2.0)
ROBOT_GOAL = (14.0, 8.0)
EXAMPLES_PER_PEDESTRIAN = 4


def yard_scene() -> Scene:
    """16 x 10 m yard with a pillar, a crate and a wall piece; two flows cross it."""
    obstacles = (Circle((6.0, 5.0), 0.8), Rectangle((10.5, 3.0), (1.6, 1.0), 20.0), Wall((9.0, 7.0), (12.0, 7.5), 0.3))
    regions = (Region("west", Rectangle((1.0, 5.0), (1.2, 8.0))), Region("east", Rectangle((15.0, 5.0), (1.2, 8.0))),
               Region("south", Rectangle((8.0, 1.0), (6.0, 1.2))), Region("north", Rectangle((8.0, 9.0), (6.0, 1.2))))
    flows = (Flow("w2e", "west", "east", 1.2), Flow("e2w", "east", "west", 1.0), Flow("s2n", "south", "north", 0.6))
    return Scene("yard", Bounds(0, 0, 16, 10), obstacles, regions, flows,
                 sim=PopulationLimits(max_population=60, initial_population=25))


def record_episode(path, steps: int = 20, seed: int = 0, scene: Scene | None = None, k: int = K_MODES) -> Path:
    """Simulate ``steps`` steps and write a recording with all layers to ``path``; returns the path."""
    scene = scene or yard_scene()
    sim = Simulator(scene, seed=seed)
    robot = sim.add_robot(radius=0.3, position=ROBOT_START)
    goal = np.array(ROBOT_GOAL)
    writer = EpisodeWriter(scene, robot=RobotSpec(0.3, ROBOT_GOAL, 0.4, 4.0), info={"seed": seed, "test": True})
    predictor = CVMS(k=k, seed=seed)
    history: dict[int, list[tuple[int, np.ndarray]]] = {}
    issued: list[tuple[int, np.ndarray, np.ndarray]] = []  # (step, ids, modes)
    for step in range(steps):
        to_goal = goal - robot.position
        sim.set_robot_velocity(0.8 * to_goal / max(np.linalg.norm(to_goal), 1e-9))
        state = sim.step()
        for i, p in zip(state.ids, state.positions):
            history.setdefault(int(i), []).append((step, p.copy()))
        past, mask = _observed(history, state.ids, step)
        modes = predictor.predict(past, mask) if len(state.ids) else np.zeros((0, k, T_PRED, 2))
        issued.append((step, state.ids.copy(), modes))
        plan = robot.position + np.linspace(0, 1, 8)[1:, None] * (goal - robot.position)
        d_ped, d_obs = sim.robot_clearance()
        writer.add_step(state, plan=plan, predictions=Predictions(state.ids, modes),
                        examples=_examples(history, state.ids, step),
                        metrics={"clearance_m": min(d_ped, d_obs), **_online_error(issued, history, step)})
    writer.save(path, outcome="timeout")
    return Path(path)


def _observed(history, ids, step) -> tuple[np.ndarray, np.ndarray]:
    past = np.zeros((len(ids), T_OBS, 2))
    mask = np.zeros((len(ids), T_OBS), bool)
    for row, i in enumerate(ids):
        for s, p in history[int(i)]:
            t = s - (step - T_OBS + 1)
            if 0 <= t < T_OBS:
                past[row, t], mask[row, t] = p, True
    return past, mask


def _examples(history, ids, step) -> InContextExamples:
    """For each pedestrian: windows (past + future as observed so far, padded) of the others."""
    length = T_OBS + T_PRED
    windows = {}
    for i, track in history.items():
        if len(track) >= 4:
            pts = np.array([p for _, p in track[-length:]])
            windows[i] = np.concatenate([pts, np.repeat(pts[-1:], length - len(pts), axis=0)])
    query, traj, rank, sim = [], [], [], []
    for i in ids:
        i = int(i)
        others = [j for j in windows if j != i]
        if not others or i not in windows:
            continue
        start = windows[i][0]
        dist = np.array([np.linalg.norm(windows[j][0] - start) for j in others])
        for r, o in enumerate(np.argsort(dist)[:EXAMPLES_PER_PEDESTRIAN]):
            query.append(i)
            traj.append(windows[others[o]])
            rank.append(r)
            sim.append(1.0 / (1.0 + dist[o]))
    return InContextExamples(np.array(query, np.int64), np.array(traj).reshape(-1, length, 2),
                             np.array(rank, np.int32), np.array(sim))


def _online_error(issued, history, step) -> dict[str, float]:
    """minADE/minFDE [m] of the prediction issued T_PRED steps ago, over those still present."""
    if step < T_PRED:
        return {"min_ade_m": float("nan"), "min_fde_m": float("nan")}
    s0, ids, modes = issued[step - T_PRED]
    ade, fde = [], []
    for row, i in enumerate(ids):
        future = {s: p for s, p in history[int(i)] if s0 < s <= step}
        if len(future) != T_PRED:
            continue
        truth = np.array([future[s] for s in range(s0 + 1, step + 1)])
        err = np.linalg.norm(modes[row] - truth, axis=-1)  # (K, T)
        ade.append(err.mean(1).min())
        fde.append(err[:, -1].min())
    return {"min_ade_m": float(np.mean(ade)) if ade else float("nan"),
            "min_fde_m": float(np.mean(fde)) if fde else float("nan")}
