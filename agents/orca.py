"""ORCA (van den Berg et al., "Reciprocal n-body collision avoidance", ISRR 2011) through the
maintained ``pyrvo`` binding of the RVO2 library (optional extra: ``pip install "crowd-testbed[orca]"``).

Every decision step the robot and every perceived person go into an RVO2 simulator (the static
obstacles of the map go in once, as polygons; the scene bounds as one clockwise boundary). People
get their estimated present position and velocity (last two detections), and that velocity as their
preferred velocity; the robot's preferred velocity points down the static map's geodesic distance
field at ``v_max`` (slowing within a step of the goal). One RVO2 step gives the robot's new
velocity, which is the action. As in CrowdNav's ORCA baseline, the people are assumed to reciprocate
(take half the avoidance), which they do not when the robot is invisible to them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.base import Agent, RobotModel, velocity_to_action
from agents.map_knowledge import MapKnowledge

__all__ = ["ORCAConfig", "ORCARobot", "require_pyrvo"]


def require_pyrvo():
    """The ``pyrvo`` module, or a one-line UserError saying how to install it."""
    from testbed.errors import UserError

    try:
        import pyrvo
    except ImportError:
        raise UserError("agent 'orca' needs the optional pyrvo binding of RVO2: pip install 'crowd-testbed[orca]' "
                        "(or pip install pyrvo)") from None
    return pyrvo


@dataclass(frozen=True)
class ORCAConfig:
    """RVO2 parameters: neighbor_dist [m], max_neighbors, time_horizon [s] (people),
    time_horizon_obst [s] (obstacles), safety_margin [m] added to the robot's radius."""

    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    time_horizon: float = 5.0
    time_horizon_obst: float = 2.0
    safety_margin: float = 0.05


class ORCARobot(Agent):
    """ORCA robot via pyrvo (see the module docstring)."""

    def __init__(self, robot: RobotModel | None = None, config: ORCAConfig | None = None,
                 map_knowledge: MapKnowledge | None = None):
        super().__init__(robot)
        self.pyrvo = require_pyrvo()
        self.config = config or ORCAConfig()
        self.map = map_knowledge
        self._polygons = _obstacle_polygons(map_knowledge) if map_knowledge is not None else []

    def _simulator(self):
        cfg, robot = self.config, self.robot
        sim = self.pyrvo.RVOSimulator()
        sim.set_time_step(robot.dt)
        sim.set_agent_defaults(cfg.neighbor_dist, cfg.max_neighbors, cfg.time_horizon, cfg.time_horizon_obst,
                               robot.radius + cfg.safety_margin, robot.v_max)
        for poly in self._polygons:
            sim.add_obstacle([(float(x), float(y)) for x, y in poly])
        if self._polygons:
            sim.process_obstacles()
        return sim

    def goal_direction(self, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
        from agents.motion import descent_direction

        if self.map is None:
            d = goal - pos
            return d / max(float(np.hypot(*d)), 1e-9)
        return descent_direction(self.map.field(goal), pos[None], goal)[0]

    def act(self, observation: dict) -> np.ndarray:
        robot, cfg = self.robot, self.config
        pos, vel, heading, goal = self._robot_state(observation)
        sim = self._simulator()
        me = sim.add_agent(_xy(pos))
        sim.set_agent_velocity(me, _xy(vel))
        dist = float(np.hypot(*(goal - pos)))
        pref = self.goal_direction(pos, goal) * min(robot.v_max, dist / robot.dt)
        sim.set_agent_pref_velocity(me, _xy(pref))
        _, people, pvel, radii = self._people_now(observation)
        for p, v, r in zip(people, pvel, radii):
            speed = float(np.hypot(*v))
            i = sim.add_agent(_xy(p), cfg.neighbor_dist, cfg.max_neighbors, cfg.time_horizon,
                              cfg.time_horizon_obst, float(r), max(speed, 1e-3) * 1.5)
            sim.set_agent_velocity(i, _xy(v))
            sim.set_agent_pref_velocity(i, _xy(v))
        sim.do_step()
        out = sim.get_agent_velocity(me)
        new = np.array([out.x, out.y], np.float64)
        self.plan = pos + np.arange(2)[:, None] * robot.dt * new
        return velocity_to_action(new, heading, robot)


def _xy(v) -> tuple[float, float]:
    return float(v[0]), float(v[1])


def _obstacle_polygons(map_knowledge: MapKnowledge) -> list[np.ndarray]:
    """Counter-clockwise obstacle polygons ``(n, 2)`` of the map's scene, plus the bounds as a clockwise
    boundary (RVO2's convention for an enclosing wall)."""
    from shapely.geometry import MultiPolygon, Polygon
    from shapely.geometry.polygon import orient

    scene = map_knowledge.static_map.scene
    union = scene.obstacle_union()
    geoms = [] if union.is_empty else (list(union.geoms) if isinstance(union, MultiPolygon) else [union])
    out = []
    for g in geoms:
        if not isinstance(g, Polygon) or g.area < 1e-6:
            continue
        g = orient(g.simplify(0.02), 1.0)
        out.append(np.asarray(g.exterior.coords)[:-1])
    b = scene.bounds
    out.append(np.array([[b.xmin, b.ymin], [b.xmin, b.ymax], [b.xmax, b.ymax], [b.xmax, b.ymin]], float))
    return out
