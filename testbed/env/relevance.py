"""Who can matter to the planner: the reach test of the fast closed loop.

A planner that looks ``horizon`` steps of ``dt`` ahead can only be affected by a person who can come
near a place the robot can reach within that time. At lead time ``t_h = h dt`` (h = 0..horizon) the
robot is inside the disc of radius ``v_robot t_h`` around its position ``r``; a person is taken to
be inside the disc of radius ``deviation t_h`` around their constant-velocity extrapolation
``p + v t_h`` (``deviation`` [m/s] is how far from constant velocity a person may turn or speed up,
1 m/s by default: about 4.8 m off the straight line after 4.8 s, more than a walker's modes spread).
The person is **relevant** when, for some h,

    | p + v t_h - r |  <=  (v_robot + deviation) t_h + margin,

i.e. their extrapolation enters the robot's reach disc grown by the deviation and by ``margin`` [m]
(the radii of both and the planner's comfort distance, 1.5 m by default). This is the documented
radius: ``(v_robot + deviation) t_h + margin`` around the robot, growing with the lead time, tested
against each person's constant-velocity path. Everyone else gets a constant-velocity prediction
(K identical modes), and the prediction wrapper reports them as such.

People never observed are not relevant. ``v`` is the velocity of the last two observed steps
(:func:`testbed.predict.baselines.last_state`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed import T_PRED
from testbed.predict.baselines import last_state

__all__ = ["RelevanceConfig", "relevant_people", "constant_velocity_modes"]

DT = 0.4
"""Observation step [s] (the ETH-UCY rate)."""


@dataclass(frozen=True)
class RelevanceConfig:
    """Settings of the reach test (see the module docstring).

    v_robot: the robot's speed limit [m/s] (None: the env's ``v_max``). horizon: lead steps (the
    planner's horizon, default T_PRED = 12). deviation [m/s] and margin [m]: see the module docstring.
    """

    v_robot: float | None = None
    horizon: int = T_PRED
    deviation: float = 1.0
    margin: float = 1.5

    def __post_init__(self) -> None:
        if self.v_robot is not None and not self.v_robot >= 0:
            raise ValueError(f"RelevanceConfig.v_robot must be >= 0 [m/s], got {self.v_robot!r}")
        if not 1 <= self.horizon <= T_PRED:
            raise ValueError(f"RelevanceConfig.horizon must be in 1..{T_PRED}, got {self.horizon!r}")
        if not self.deviation >= 0 or not self.margin >= 0:
            raise ValueError(f"RelevanceConfig: deviation ({self.deviation!r}) and margin ({self.margin!r}) must be >= 0")


def relevant_people(past: np.ndarray, mask: np.ndarray, robot_xy: np.ndarray, v_robot: float,
                    config: RelevanceConfig = RelevanceConfig()) -> np.ndarray:
    """``(N,)`` bool: who passes the reach test.

    past ``(N, T_OBS, 2)`` world [m], mask ``(N, T_OBS)`` bool, robot_xy ``(2,)`` [m], v_robot [m/s].
    """
    past = np.asarray(past, np.float64)
    mask = np.asarray(mask, bool)
    pos, vel, observed = last_state(past, mask)  # vel [m/step]
    h = np.arange(config.horizon + 1, dtype=np.float64)  # (H+1,)
    path = pos[:, None] + vel[:, None] * h[None, :, None]  # (N, H+1, 2)
    dist = np.linalg.norm(path - np.asarray(robot_xy, np.float64), axis=-1)  # (N, H+1)
    reach = (float(v_robot) + config.deviation) * DT * h + config.margin  # (H+1,)
    return observed & (dist <= reach).any(axis=1)


def constant_velocity_modes(past: np.ndarray, mask: np.ndarray, k: int, t_pred: int = T_PRED) -> np.ndarray:
    """Constant-velocity futures ``(N, k, t_pred, 2)`` world [m] (k identical modes; 0 for people never
    observed)."""
    pos, vel, observed = last_state(np.asarray(past, np.float64), np.asarray(mask, bool))
    steps = np.arange(1, t_pred + 1, dtype=np.float64)[None, :, None]
    out = np.where(observed[:, None, None], pos[:, None] + vel[:, None] * steps, 0.0)  # (N, t_pred, 2)
    return np.broadcast_to(out[:, None], (len(out), k, t_pred, 2)).copy()
