"""Gymnasium environments over the crowd simulator, and their wrappers.

Importing this package registers the environment ids (``import testbed.env`` is enough)::

    import gymnasium, testbed.env
    env = gymnasium.make("testbed/CrowdNav-v0")            # or any id in ENV_IDS, with overrides:
    env = gymnasium.make("testbed/CrowdNav-v0", scene="procedural:corridor?width=4", density=1.5)

Ids (all :class:`CrowdNavEnv` with the overrides shown; everything else at the
:class:`CrowdNavConfig` defaults: scene ``plaza_pillars``, holonomic, visible robot, density 1):

- ``testbed/CrowdNav-v0``: the defaults.
- ``testbed/CrowdNav-unicycle-v0``: ``kinematics="unicycle"`` (actions: forward speed, turn rate).
- ``testbed/CrowdNav-dense-v0``: ``density=2.0`` (twice the arrivals and the population).
- ``testbed/CrowdNav-obstacles-v0``: ``scene="obstacle_field"`` (a yard with 24 mixed obstacles).
- ``testbed/CrowdNav-invisible-v0``: ``robot_visible=False, privileged_future=True`` (CrowdNav's
  invisible robot; ``info`` then carries the true future, for the oracle).

:class:`PredictionWrapper` adds a predictor's futures to the observation and grows its pool online.
"""

from __future__ import annotations

import gymnasium

from testbed.env.crowd_nav import CrowdNavConfig, CrowdNavEnv, RewardConfig
from testbed.env.episode_metrics import RecordNavMetrics
from testbed.env.perception import PeopleFrame, Perception, PerceptionConfig, TrackHistory
from testbed.env.prediction import PredictionWrapper
from testbed.env.static_map import StaticMap

__all__ = [
    "CrowdNavEnv",
    "CrowdNavConfig",
    "RewardConfig",
    "RecordNavMetrics",
    "PerceptionConfig",
    "Perception",
    "PeopleFrame",
    "TrackHistory",
    "StaticMap",
    "PredictionWrapper",
    "ENV_IDS",
]

ENTRY_POINT = "testbed.env.crowd_nav:CrowdNavEnv"

ENV_IDS: dict[str, dict] = {
    "testbed/CrowdNav-v0": {},
    "testbed/CrowdNav-unicycle-v0": {"kinematics": "unicycle"},
    "testbed/CrowdNav-dense-v0": {"density": 2.0},
    "testbed/CrowdNav-obstacles-v0": {"scene": "obstacle_field"},
    "testbed/CrowdNav-invisible-v0": {"robot_visible": False, "privileged_future": True},
}
"""Registered id -> the overrides it applies to :class:`CrowdNavConfig`."""

for _id, _kwargs in ENV_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=ENTRY_POINT, kwargs=dict(_kwargs), disable_env_checker=False)
