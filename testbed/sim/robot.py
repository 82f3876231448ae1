"""The robot's body in the crowd: a kinematic disc that the caller drives by velocity or pose.

Pedestrians see a visible robot as one more neighbour in their social force and bump into it
physically (it is kinematic, so it pushes them and is never pushed). An invisible robot
(``visible=False``, as in CrowdNav's invisible-robot setting) is ignored by the steering and
collides with nothing (its shape filter matches no category). The simulator never constrains the
robot's motion: the caller is responsible for keeping it out of walls; :meth:`RobotBody.clearance`
reports how close it is to people and obstacles.
"""

from __future__ import annotations

import numpy as np
import pymunk

from testbed.sim.world import GHOST_CATEGORY, PED_CATEGORY, ROBOT_CATEGORY

__all__ = ["RobotBody", "KINEMATICS"]

KINEMATICS = ("holonomic", "unicycle")
"""How a robot may be driven: ``holonomic`` (a world velocity) or ``unicycle`` (forward speed, turn rate);
the env's action space and the agents' controllers both follow this."""


class RobotBody:
    """A kinematic disc of ``radius`` [m]; ``visible`` decides whether pedestrians react to it."""

    def __init__(self, radius: float, position, visible: bool = True):
        if not radius > 0:
            raise ValueError(f"RobotBody: radius must be > 0 [m], got {radius}")
        self.radius = float(radius)
        self.visible = bool(visible)
        self.body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.body.position = (float(position[0]), float(position[1]))
        self.shape = pymunk.Circle(self.body, self.radius)
        self.shape.elasticity = 0.0
        self.shape.friction = 0.05
        if visible:
            self.shape.filter = pymunk.ShapeFilter(categories=ROBOT_CATEGORY, mask=PED_CATEGORY)
        else:
            self.shape.filter = pymunk.ShapeFilter(categories=GHOST_CATEGORY, mask=0)
        # (a kinematic body never collides with static obstacles: the caller keeps it out of walls)

    @property
    def position(self) -> np.ndarray:
        """Centre [m], ``(2,)``."""
        return np.array(self.body.position, dtype=float)

    @property
    def velocity(self) -> np.ndarray:
        """Velocity [m/s], ``(2,)``."""
        return np.array(self.body.velocity, dtype=float)

    def set_velocity(self, velocity) -> None:
        """Velocity [m/s] held until changed; the physics integrates the pose from it."""
        v = np.asarray(velocity, dtype=float).reshape(2)
        if not np.isfinite(v).all():
            raise ValueError(f"RobotBody.set_velocity: non-finite velocity {v}")
        self.body.velocity = (float(v[0]), float(v[1]))

    def set_pose(self, position, velocity=None) -> None:
        """Teleport to ``position`` [m] (and optionally set ``velocity`` [m/s])."""
        p = np.asarray(position, dtype=float).reshape(2)
        if not np.isfinite(p).all():
            raise ValueError(f"RobotBody.set_pose: non-finite position {p}")
        self.body.position = (float(p[0]), float(p[1]))
        if velocity is not None:
            self.set_velocity(velocity)
        space = self.body.space
        if space is not None:
            space.reindex_shapes_for_body(self.body)
