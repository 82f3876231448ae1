"""SocialForceRobot: a reactive robot driven by social forces from what it perceives now.

After Helbing & Molnar, "Social force model for pedestrian dynamics" (Phys. Rev. E 51, 1995): the
robot relaxes towards its desired velocity (towards the goal) with relaxation time ``tau`` [s] and is
pushed away from each perceived person by A exp((r_ij - d_ij) / B) (anisotropic: people behind
it count ``anisotropy`` times as much as those ahead) and from obstacle surfaces (the observation's
``obstacle_rays`` hit points) by A_o exp((r - d) / B_o). Integrated with one explicit Euler step per
decision step.

What it leaves out: any prediction (present positions only; its velocities are not used in the
forces), groups, the people's own reaction to it, and planning: it can oscillate in front of a
person walking towards it and stall in dense crowds.

Goal direction: straight at the goal, or (``map_knowledge`` given) down the geodesic distance field
of the static map, so it walks around obstacles instead of into them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.base import Agent, RobotModel, velocity_to_action
from agents.map_knowledge import MapKnowledge

__all__ = ["SocialForceConfig", "SocialForceRobot"]


@dataclass(frozen=True)
class SocialForceConfig:
    """Parameters of :class:`SocialForceRobot`.

    tau: relaxation time towards the desired velocity [s]. ped_strength A [m/s^2] and ped_range
    B [m]: person repulsion. anisotropy (lambda in [0, 1]): weight of people behind the robot.
    obstacle_strength A_o [m/s^2], obstacle_range B_o [m]: obstacle repulsion. cutoff: people and
    obstacle hits beyond this clearance [m] exert no force.
    """

    tau: float = 0.5
    ped_strength: float = 3.0
    ped_range: float = 0.4
    anisotropy: float = 0.35
    obstacle_strength: float = 4.0
    obstacle_range: float = 0.2
    cutoff: float = 3.0


class SocialForceRobot(Agent):
    """Reactive social-force robot (see the module docstring)."""

    def __init__(self, robot: RobotModel | None = None, config: SocialForceConfig | None = None,
                 map_knowledge: MapKnowledge | None = None):
        super().__init__(robot)
        self.config = config or SocialForceConfig()
        self.map = map_knowledge
        self._velocity = np.zeros(2)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._velocity = np.zeros(2)

    def goal_direction(self, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Unit direction ``(2,)`` to walk in: down the geodesic field, or straight at the goal."""
        straight = goal - pos
        dist = float(np.hypot(*straight))
        if dist < 1e-9:
            return np.zeros(2)
        if self.map is not None:
            field = self.map.field(goal)
            h = 0.1
            probe = pos + h * np.array([[1.0, 0], [-1.0, 0], [0, 1.0], [0, -1.0]])
            d = field.goal_distance(probe)
            grad = np.array([d[0] - d[1], d[2] - d[3]]) / (2 * h)
            norm = float(np.hypot(*grad))
            if norm > 1e-6 and dist > 1.0:
                return -grad / norm
        return straight / dist

    def act(self, observation: dict) -> np.ndarray:
        cfg, robot = self.config, self.robot
        pos, vel, heading, goal = self._robot_state(observation)
        dist = float(np.hypot(*(goal - pos)))
        desired = self.goal_direction(pos, goal) * min(robot.v_max, dist / robot.dt)
        force = (desired - vel) / cfg.tau
        _, people, _, radii = self._people_now(observation)
        if len(people):
            rel = pos - people  # (n, 2) from each person to the robot
            d = np.linalg.norm(rel, axis=1)
            n = rel / np.maximum(d, 1e-6)[:, None]
            gap = d - radii - robot.radius
            near = gap < cfg.cutoff
            heading_dir = desired / max(float(np.hypot(*desired)), 1e-9)
            cos = -(n @ heading_dir)  # 1 when the person is straight ahead
            weight = cfg.anisotropy + (1 - cfg.anisotropy) * (1 + cos) / 2
            mag = cfg.ped_strength * np.exp(-gap / cfg.ped_range) * weight * near
            force += (mag[:, None] * n).sum(axis=0)
        rays = np.asarray(observation["obstacle_rays"], np.float64)
        ang = 2 * np.pi * np.arange(len(rays)) / len(rays)
        dirs = np.stack([np.cos(ang), np.sin(ang)], -1)
        gap = rays - robot.radius
        hit = gap < cfg.cutoff
        mag = cfg.obstacle_strength * np.exp(-gap / cfg.obstacle_range) * hit
        force -= (mag[:, None] * dirs).sum(axis=0)
        new = vel + robot.dt * force
        speed = float(np.hypot(*new))
        if speed > robot.v_max:
            new *= robot.v_max / speed
        self._velocity = new
        self.plan = pos + np.arange(2)[:, None] * robot.dt * new
        return velocity_to_action(new, heading, robot)
