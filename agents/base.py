"""The interface every robot agent implements, and the robot model agents plan for.

An agent maps one observation of :class:`testbed.env.CrowdNavEnv` (optionally with the
:class:`testbed.env.PredictionWrapper`'s ``ped_future_pred``) to one action::

    agent = make_agent("mpc_cv", env=env)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    while True:
        obs, reward, terminated, truncated, info = env.step(agent.act(obs))
        if terminated or truncated:
            break

Agents see only the observation, plus what they were given at construction (the robot model and,
for some, the static map: see :mod:`agents.map_knowledge`). They never read ``info``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from testbed import OBS_DT
from testbed.sim.robot import KINEMATICS

__all__ = ["Agent", "RobotModel", "velocity_to_action", "KINEMATICS"]


@dataclass(frozen=True)
class RobotModel:
    """What an agent knows about its own body and controls.

    kinematics: ``"holonomic"`` (action = world velocity (vx, vy) [m/s]) or ``"unicycle"``
        (action = (forward speed v [m/s], turn rate omega [rad/s])).
    v_max: speed limit [m/s]. omega_max: turn-rate limit [rad/s] (unicycle only).
    radius: body radius [m]. dt: decision step [s] (each action is held this long).
    goal_radius: the goal counts as reached within this distance [m].
    """

    kinematics: str = "holonomic"
    v_max: float = 1.0
    omega_max: float = 2.0
    radius: float = 0.3
    dt: float = OBS_DT
    goal_radius: float = 0.3

    def __post_init__(self) -> None:
        if self.kinematics not in KINEMATICS:
            raise ValueError(f"RobotModel.kinematics: expected one of {KINEMATICS}, got {self.kinematics!r}")
        for name in ("v_max", "omega_max", "radius", "dt", "goal_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RobotModel.{name}: expected a value > 0, got {getattr(self, name)!r}")

    @classmethod
    def from_env(cls, env) -> "RobotModel":
        """The robot of a :class:`~testbed.env.CrowdNavEnv` (or any wrapper around one)."""
        base = env.unwrapped
        cfg = getattr(base, "config", None)
        robot = getattr(cfg, "robot", None)
        if robot is None or not hasattr(robot, "kinematics"):
            raise TypeError(f"RobotModel.from_env: expected a CrowdNavEnv, got {type(base).__name__}")
        return cls(kinematics=robot.kinematics, v_max=robot.v_max, omega_max=robot.omega_max, radius=robot.radius,
                   dt=float(base.dt), goal_radius=robot.goal_radius)


def velocity_to_action(velocity: np.ndarray, heading: float, robot: RobotModel) -> np.ndarray:
    """The action that best realises a desired world velocity ``(2,)`` [m/s] from ``heading`` [rad].

    Holonomic: the velocity, scaled down to ``v_max``. Unicycle: turn towards it as fast as allowed
    (omega = clip(angle error / dt)); forward speed = desired speed * max(cos(remaining error), 0), so
    the robot slows while facing away. Returns ``(2,)`` float32.
    """
    v = np.asarray(velocity, dtype=np.float64).reshape(2)
    speed = float(np.hypot(*v))
    if robot.kinematics == "holonomic":
        if speed > robot.v_max:
            v = v * (robot.v_max / speed)
        return v.astype(np.float32)
    if speed < 1e-9:
        return np.zeros(2, np.float32)
    err = float(np.angle(np.exp(1j * (np.arctan2(v[1], v[0]) - heading))))
    omega = float(np.clip(err / robot.dt, -robot.omega_max, robot.omega_max))
    left = err - omega * robot.dt
    forward = min(speed, robot.v_max) * max(np.cos(left), 0.0)
    return np.array([forward, omega], np.float32)


class Agent(abc.ABC):
    """A robot policy: ``act(observation) -> action``; ``reset(seed)`` between episodes.

    name: the registry name (set by :func:`agents.make_agent`).
    robot: the :class:`RobotModel` it plans for.
    plan: the positions ``(H + 1, 2)`` [m] it intends to visit (current first) after the latest
        ``act``, or None when it does not plan ahead (for recordings and the viewer).
    predictor: registry name of the predictor whose ``ped_future_pred`` it reads (``None``: it needs
        no predictions); the evaluation wraps the env accordingly.
    """

    name: str = "agent"
    predictor: str | None = None

    def __init__(self, robot: RobotModel | None = None):
        self.robot = robot or RobotModel()
        self.plan: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> None:
        """Forget the previous episode; ``seed`` seeds any randomness the agent uses."""
        self.plan = None

    @abc.abstractmethod
    def act(self, observation: dict) -> np.ndarray:
        """The action ``(2,)`` float32 for ``observation`` (a CrowdNavEnv observation dict)."""

    # -- shared observation helpers -------------------------------------------------------------
    @staticmethod
    def _robot_state(observation: dict) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """(position ``(2,)``, velocity ``(2,)``, heading [rad], goal ``(2,)``) as float64."""
        try:
            pos = np.asarray(observation["robot_position"], np.float64).reshape(2)
            vel = np.asarray(observation["robot_velocity"], np.float64).reshape(2)
            heading = float(np.asarray(observation["robot_heading"]).reshape(-1)[0])
            goal = np.asarray(observation["goal"], np.float64).reshape(2)
        except KeyError as err:
            raise KeyError(f"agent: the observation has no {err.args[0]!r}; expected a CrowdNavEnv observation "
                           f"(keys: robot_position, robot_velocity, robot_heading, goal, ped_past, ...)") from None
        return pos, vel, heading, goal

    def _people_now(self, observation: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """People perceived: (slots ``(n,)``, latest detected positions ``(n, 2)`` [m], velocities
        ``(n, 2)`` [m/s] from the last two detections (0 when fewer), radii ``(n,)`` [m])."""
        past = np.asarray(observation["ped_past"], np.float64)  # (N, T, 2)
        mask = np.asarray(observation["ped_mask"]) > 0.5  # (N, T)
        radii = np.asarray(observation["ped_radius"], np.float64)
        slots = np.flatnonzero(mask.any(axis=1))
        m = mask[slots]
        T = m.shape[1]
        last = T - 1 - np.argmax(m[:, ::-1], axis=1)
        rows = slots
        pos = past[rows, last]
        prev_ok = (last >= 1) & m[np.arange(len(slots)), np.maximum(last - 1, 0)]
        prev = past[rows, np.maximum(last - 1, 0)]
        dt = self.robot.dt
        vel = np.where(prev_ok[:, None], (pos - prev) / dt, 0.0)
        pos = pos + vel * (T - 1 - last)[:, None] * dt  # extrapolate stale tracks to now
        return slots, pos, vel, radii[slots]
