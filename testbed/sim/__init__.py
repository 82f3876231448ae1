"""Crowd simulator: pymunk world, social-force steering, routing around obstacles, spawning and
despawning, the robot body, recording at the observation rate. :class:`Simulator` is the facade."""

from testbed.sim.clearance import ClearanceField, exact_clearance
from testbed.sim.population import STOP_DWELL, STOP_PASS, STOP_SINK, AgentTable, Arrival, Spawner
from testbed.sim.recorder import TrackRecorder
from testbed.sim.robot import RobotBody
from testbed.sim.routing import RouteMap, RoutingField, RoutingParams, route_map, sample_directions
from testbed.sim.simulator import SimConfig, SimState, Simulator
from testbed.sim.steering import (Agents, NeighbourList, SocialForceParams, clip_norm, goal_force,
                                  interaction_force, neighbour_pairs, social_force, wall_guard)
from testbed.sim.world import PhysicsParams, PhysicsWorld

__all__ = [
    "Simulator",
    "SimConfig",
    "SimState",
    "SocialForceParams",
    "RoutingParams",
    "PhysicsParams",
    "RobotBody",
    "PhysicsWorld",
    "RouteMap",
    "RoutingField",
    "route_map",
    "sample_directions",
    "ClearanceField",
    "exact_clearance",
    "Agents",
    "social_force",
    "interaction_force",
    "goal_force",
    "clip_norm",
    "neighbour_pairs",
    "NeighbourList",
    "wall_guard",
    "AgentTable",
    "Arrival",
    "Spawner",
    "STOP_PASS",
    "STOP_DWELL",
    "STOP_SINK",
    "TrackRecorder",
]
