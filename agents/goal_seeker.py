"""GoalSeeker: drive straight at the goal at full speed, blind to people and obstacles (a baseline)."""

from __future__ import annotations

import numpy as np

from agents.base import Agent, RobotModel, velocity_to_action

__all__ = ["GoalSeeker"]


class GoalSeeker(Agent):
    """Straight at the goal at ``v_max`` (slowing to land on it), ignoring people and obstacles.

    The lower bound of the comparison: its collisions are what a robot that does not look gets.
    ``plan`` is the straight segment it will drive over the next ``plan_steps`` steps.
    """

    def __init__(self, robot: RobotModel | None = None, plan_steps: int = 12):
        super().__init__(robot)
        self.plan_steps = int(plan_steps)

    def act(self, observation: dict) -> np.ndarray:
        pos, _, heading, goal = self._robot_state(observation)
        to_goal = goal - pos
        dist = float(np.hypot(*to_goal))
        if dist < 1e-9:
            self.plan = pos[None].copy()
            return np.zeros(2, np.float32)
        speed = min(self.robot.v_max, dist / self.robot.dt)
        velocity = to_goal / dist * speed
        steps = np.arange(self.plan_steps + 1)[:, None] * self.robot.dt
        self.plan = pos + np.minimum(steps * speed, dist) * (to_goal / dist)
        return velocity_to_action(velocity, heading, self.robot)
