"""Metrics, one definition each.

Prediction: displacement errors of K predicted futures against the true future.
Navigation: per-episode safety and efficiency of a robot among people, their aggregation over
episodes, and Wilson intervals for rates (definitions in ``../shared/DESIGN.md`` "Metrics").
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from testbed import OBS_DT, T_PRED

__all__ = [
    "displacement",
    "min_ade",
    "min_fde",
    "min_ade_fde",
    "ranked_ade",
    "ranked_fde",
    # navigation
    "DISCOMFORT_DISTANCE",
    "INTIMATE_DISTANCE",
    "PERSONAL_DISTANCE",
    "OUTCOMES",
    "robot_clearance",
    "path_length",
    "mean_jerk",
    "heading_change",
    "prediction_intrusion",
    "classify_outcome",
    "wilson_interval",
    "NavEpisodeMetrics",
    "NavEpisode",
    "navigation_metrics",
    "aggregate_navigation",
]


# ============================================================================================
# Prediction metrics
# ============================================================================================

def _check(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.ndim < 3 or pred.shape[-1] != 2:
        raise ValueError(f"metrics: pred has shape {pred.shape}, expected (..., K, T, 2)")
    if gt.shape != pred.shape[:-3] + pred.shape[-2:]:
        raise ValueError(f"metrics: gt has shape {gt.shape}, expected {pred.shape[:-3] + pred.shape[-2:]} "
                         f"to match pred {pred.shape}")
    return pred, gt


def displacement(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Euclidean error per mode and step [m]: pred ``(..., K, T, 2)``, gt ``(..., T, 2)`` -> ``(..., K, T)``."""
    pred, gt = _check(pred, gt)
    return np.linalg.norm(pred - gt[..., None, :, :], axis=-1)


def min_ade(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """minADE_K per sample [m]: the smallest over K of the mean error over T. ``(..., K, T, 2)`` -> ``(...)``."""
    return displacement(pred, gt).mean(-1).min(-1)


def min_fde(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """minFDE_K per sample [m]: the smallest over K of the final-step error. ``(..., K, T, 2)`` -> ``(...)``."""
    return displacement(pred, gt)[..., -1].min(-1)


def min_ade_fde(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """Means over all samples of minADE_K and minFDE_K [m] (each minimised independently over K)."""
    d = displacement(pred, gt)
    return float(d.mean(-1).min(-1).mean()), float(d[..., -1].min(-1).mean())


def ranked_ade(pred: np.ndarray, gt: np.ndarray, rank: int = 0, order: np.ndarray | None = None) -> np.ndarray:
    """ADE [m] of the mode ranked ``rank`` (0 = best-ranked) per sample -> ``(...)``.

    ``order`` ``(..., K)`` lists mode indices best first (e.g. by predicted probability); without it
    the modes are taken as already ranked (mode 0 first).
    """
    return _ranked(displacement(pred, gt).mean(-1), rank, order)


def ranked_fde(pred: np.ndarray, gt: np.ndarray, rank: int = 0, order: np.ndarray | None = None) -> np.ndarray:
    """FDE [m] of the mode ranked ``rank`` per sample -> ``(...)``; see :func:`ranked_ade`."""
    return _ranked(displacement(pred, gt)[..., -1], rank, order)


def _ranked(err: np.ndarray, rank: int, order: np.ndarray | None) -> np.ndarray:
    K = err.shape[-1]
    if not 0 <= rank < K:
        raise ValueError(f"metrics: rank={rank} outside [0, K={K})")
    if order is None:
        return err[..., rank]
    order = np.asarray(order, dtype=np.int64)
    if order.shape != err.shape:
        raise ValueError(f"metrics: order has shape {order.shape}, expected {err.shape}")
    return np.take_along_axis(err, order[..., rank : rank + 1], axis=-1)[..., 0]


# ============================================================================================
# Navigation metrics (per episode, then aggregated over episodes)
# ============================================================================================
#
# Conventions: an episode of T decision steps is recorded at T + 1 instants t = 0 (start) .. T (after
# the last action), every ``dt`` [s]. Clearance d = distance between centres minus both radii [m]
# (negative = overlap). Step frequencies are fractions of the T steps t = 1 .. T.

DISCOMFORT_DISTANCE = 0.2
"""Clearance below which a step counts as discomfort [m] (CrowdNav)."""
INTIMATE_DISTANCE = 0.45
"""Hall's intimate-zone radius, applied to clearance [m]."""
PERSONAL_DISTANCE = 1.2
"""Hall's personal-zone radius, applied to clearance [m]."""
OUTCOMES = ("success", "collision", "timeout")
"""Episode outcomes; exactly one per episode, so their rates sum to 1."""


def _robot_and_crowd(robot, peds, mask, radii):
    robot = np.asarray(robot, dtype=np.float64)
    peds = np.asarray(peds, dtype=np.float64)
    if robot.ndim != 2 or robot.shape[1] != 2:
        raise ValueError(f"metrics: robot positions have shape {robot.shape}, expected (T, 2)")
    T = len(robot)
    if peds.ndim != 3 or peds.shape[0] != T or peds.shape[2] != 2:
        raise ValueError(f"metrics: pedestrian positions have shape {peds.shape}, expected ({T}, P, 2)")
    P = peds.shape[1]
    mask = np.ones((T, P), bool) if mask is None else np.asarray(mask, dtype=bool)
    if mask.shape != (T, P):
        raise ValueError(f"metrics: pedestrian mask has shape {mask.shape}, expected {(T, P)}")
    radii = np.asarray(radii, dtype=np.float64)
    radii = np.broadcast_to(radii, (T, P)) if radii.shape in ((P,), (), (T, P)) else None
    if radii is None:
        raise ValueError(f"metrics: pedestrian radii must have shape ({P},) or ({T}, {P})")
    return robot, peds, mask, radii


def robot_clearance(robot: np.ndarray, robot_radius: float, peds: np.ndarray, mask: np.ndarray | None,
                    radii) -> np.ndarray:
    """Clearance [m] from the robot to the nearest present pedestrian at each instant.

    robot ``(T, 2)`` [m]; peds ``(T, P, 2)`` [m]; mask ``(T, P)`` bool (True = present; None: all);
    radii ``(P,)`` or ``(T, P)`` [m]. Returns ``(T,)``, inf where nobody is present.
    """
    robot, peds, mask, radii = _robot_and_crowd(robot, peds, mask, radii)
    d = np.linalg.norm(peds - robot[:, None], axis=-1) - radii - float(robot_radius)
    return np.where(mask, d, np.inf).min(axis=1, initial=np.inf)


def path_length(robot: np.ndarray) -> float:
    """Length [m] of the polyline through the robot positions ``(T, 2)``."""
    robot = np.asarray(robot, dtype=np.float64)
    return float(np.linalg.norm(np.diff(robot, axis=0), axis=1).sum()) if len(robot) > 1 else 0.0


def mean_jerk(robot: np.ndarray, dt: float = OBS_DT) -> float:
    """Mean magnitude of the jerk [m/s^3]: third finite difference of the positions ``(T, 2)`` over
    ``dt**3``, averaged over its T - 3 values (nan when T < 4)."""
    robot = np.asarray(robot, dtype=np.float64)
    if len(robot) < 4:
        return float("nan")
    return float(np.linalg.norm(np.diff(robot, n=3, axis=0), axis=1).mean() / dt**3)


def heading_change(robot: np.ndarray, dt: float = OBS_DT, min_speed: float = 0.05) -> float:
    """Cumulative absolute change of the direction of motion [rad] over positions ``(T, 2)``.

    The heading of step t is the direction of ``robot[t] - robot[t-1]``; steps slower than
    ``min_speed`` [m/s] have no heading and are skipped, so a turn on the spot counts once, between
    the moving steps around it. Each change is wrapped to [-pi, pi] before its absolute value.
    """
    v = np.diff(np.asarray(robot, dtype=np.float64), axis=0) / dt
    moving = np.linalg.norm(v, axis=1) > min_speed
    theta = np.arctan2(v[moving, 1], v[moving, 0])
    if len(theta) < 2:
        return 0.0
    dtheta = np.angle(np.exp(1j * np.diff(theta)))
    return float(np.abs(dtheta).sum())


def prediction_intrusion(robot: np.ndarray, robot_radius: float, peds: np.ndarray, mask: np.ndarray | None,
                         radii, horizon: int = T_PRED, margin: float = 0.0) -> np.ndarray:
    """Whether the robot stands where someone is about to be, at each instant ``(T,)`` bool.

    Instant t intrudes when, for some pedestrian j and some h in 1..``horizon`` with t + h < T and j
    present at t + h, the clearance between the robot AT t and j AT t + h is below ``margin`` [m],
    i.e. the robot occupies part of a pedestrian's true future footprint over the prediction horizon.
    Shapes as in :func:`robot_clearance`. Near the end of the episode the horizon is shortened.
    """
    robot, peds, mask, radii = _robot_and_crowd(robot, peds, mask, radii)
    T = len(robot)
    out = np.zeros(T, bool)
    for h in range(1, min(horizon, T - 1) + 1):
        d = np.linalg.norm(peds[h:] - robot[: T - h, None], axis=-1) - radii[h:] - float(robot_radius)
        out[: T - h] |= (mask[h:] & (d < margin)).any(axis=1)
    return out


def classify_outcome(collided: np.ndarray, reached: np.ndarray) -> tuple[str, int]:
    """Outcome of an episode from per-instant flags ``(T,)``: (``"collision"`` | ``"success"`` |
    ``"timeout"``, the instant it happened, or -1 for a timeout). The earliest event wins; a
    collision at the same instant as reaching the goal counts as a collision."""
    collided = np.asarray(collided, dtype=bool)
    reached = np.asarray(reached, dtype=bool)
    c = int(np.argmax(collided)) if collided.any() else -1
    s = int(np.argmax(reached)) if reached.any() else -1
    if c >= 0 and (s < 0 or c <= s):
        return "collision", c
    if s >= 0:
        return "success", s
    return "timeout", -1


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval (lower, upper) of a rate ``successes / trials`` (z = 1.96: 95 %).

    The set of p with |p_hat - p| <= z sqrt(p (1 - p) / n); (0, 1) when ``trials`` is 0.
    """
    if trials < 0 or not 0 <= successes <= trials:
        raise ValueError(f"wilson_interval: need 0 <= successes <= trials, got {successes}, {trials}")
    if trials == 0:
        return 0.0, 1.0
    n, p = float(trials), successes / trials
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class NavEpisodeMetrics:
    """Navigation metrics of one episode (see :func:`navigation_metrics` for each definition).

    outcome: one of :data:`OUTCOMES`; collision_kind: ``"human"``, ``"obstacle"`` or ``""``.
    stalled: a timeout in which the robot was frozen at the end (see ``stall_*`` arguments).
    steps: decision steps T; time_to_goal [s] (nan unless success); path_length [m];
    path_efficiency (shortest / max(path, shortest), nan unless success); spl (0 unless success);
    min_clearance [m] to people (inf if nobody); min_obstacle_clearance [m] (nan if not given);
    discomfort, intrusion_intimate, intrusion_personal, prediction_intrusion: fractions of steps;
    jerk [m/s^3]; heading_change [rad].
    """

    outcome: str
    collision_kind: str
    stalled: bool
    steps: int
    time_to_goal: float
    path_length: float
    path_efficiency: float
    spl: float
    min_clearance: float
    min_obstacle_clearance: float
    discomfort: float
    intrusion_intimate: float
    intrusion_personal: float
    prediction_intrusion: float
    jerk: float
    heading_change: float

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class NavEpisode:
    """One recorded episode, what :func:`navigation_metrics` scores.

    robot ``(T+1, 2)`` [m] positions at t = 0..T; peds ``(T+1, P, 2)`` [m]; ped_mask ``(T+1, P)``
    (True = present; None: all); ped_radii ``(P,)`` or ``(T+1, P)`` [m]; goal ``(2,)`` [m];
    robot_radius, goal_radius [m]; dt: step [s].
    outcome / collision_kind: as decided by the environment (which checks along the motion within
    each step); when None they are derived from the recorded instants: collision when a clearance to
    people or ``obstacle_clearance`` ``(T+1,)`` [m] is < 0, success when the distance to ``goal`` is
    <= ``goal_radius``, the earliest event winning (:func:`classify_outcome`).
    shortest_length: the shortest (e.g. geodesic) path length from start to goal [m]; default the
    straight-line distance.
    """

    robot: np.ndarray
    peds: np.ndarray
    ped_mask: np.ndarray | None
    ped_radii: Any
    goal: Any
    robot_radius: float
    goal_radius: float
    dt: float = OBS_DT
    outcome: str | None = None
    collision_kind: str | None = None
    shortest_length: float | None = None
    obstacle_clearance: np.ndarray | None = None


def navigation_metrics(episode: NavEpisode, *, horizon: int = T_PRED, stall_window_s: float = 10.0,
                       stall_distance: float = 0.5) -> NavEpisodeMetrics:
    """Metrics of one :class:`NavEpisode`. Definitions:

    - time_to_goal = (instant of success) * dt; path_length: :func:`path_length` of the whole run.
    - path_efficiency = l / max(L, l) and SPL = S * l / max(L, l) (Anderson et al. 2018), l the
      shortest length, L the path length, S = 1 on success.
    - min_clearance: :func:`robot_clearance` minimised over t = 0..T.
    - discomfort: fraction of the steps t = 1..T with clearance < :data:`DISCOMFORT_DISTANCE`;
      intrusion_intimate / intrusion_personal: the same below 0.45 m / 1.2 m.
    - prediction_intrusion: fraction of t = 1..T flagged by :func:`prediction_intrusion` (``horizon``).
    - jerk: :func:`mean_jerk`; heading_change: :func:`heading_change`.
    - stalled: a timeout where the robot moved less than ``stall_distance`` [m] (net) over the last
      ``stall_window_s`` [s] of the episode.
    """
    e = episode
    robot_radius, goal_radius, dt, outcome, collision_kind = e.robot_radius, e.goal_radius, e.dt, e.outcome, e.collision_kind
    shortest_length, obstacle_clearance = e.shortest_length, e.obstacle_clearance
    robot, peds, mask, radii = _robot_and_crowd(e.robot, e.peds, e.ped_mask, e.ped_radii)
    goal = np.asarray(e.goal, dtype=np.float64).reshape(2)
    T = len(robot) - 1
    if T < 0:
        raise ValueError("navigation_metrics: empty robot trajectory")
    clear = robot_clearance(robot, robot_radius, peds, mask, radii)
    obs_clear = None
    if obstacle_clearance is not None:
        obs_clear = np.asarray(obstacle_clearance, dtype=np.float64)
        if obs_clear.shape != (T + 1,):
            raise ValueError(f"navigation_metrics: obstacle_clearance has shape {obs_clear.shape}, expected {(T + 1,)}")
    goal_dist = np.linalg.norm(robot - goal, axis=1)
    if outcome is None:
        hit_h = clear < 0
        hit_o = obs_clear < 0 if obs_clear is not None else np.zeros(T + 1, bool)
        outcome, at = classify_outcome(hit_h | hit_o, goal_dist <= goal_radius)
        if collision_kind is None:
            collision_kind = ("human" if hit_h[at] else "obstacle") if outcome == "collision" else ""
    else:
        if outcome not in OUTCOMES:
            raise ValueError(f"navigation_metrics: outcome {outcome!r} is not one of {OUTCOMES}")
        at = T if outcome != "timeout" else -1
    collision_kind = collision_kind or ""
    L = path_length(robot)
    shortest = float(np.linalg.norm(goal - robot[0])) if shortest_length is None else float(shortest_length)
    success = outcome == "success"
    ratio = shortest / max(L, shortest) if max(L, shortest) > 0 else 1.0
    steps = clear[1:]
    frac = (lambda flags: float(np.mean(flags))) if T > 0 else (lambda flags: float("nan"))
    window = int(round(stall_window_s / dt))
    tail = robot[max(0, T - window):]
    stalled = outcome == "timeout" and float(np.linalg.norm(tail[-1] - tail[0])) < stall_distance
    intr = prediction_intrusion(robot, robot_radius, peds, mask, radii, horizon)
    return NavEpisodeMetrics(
        outcome=outcome,
        collision_kind=collision_kind,
        stalled=bool(stalled),
        steps=T,
        time_to_goal=at * dt if success else float("nan"),
        path_length=L,
        path_efficiency=ratio if success else float("nan"),
        spl=ratio if success else 0.0,
        min_clearance=float(clear.min()),
        min_obstacle_clearance=float(obs_clear.min()) if obs_clear is not None else float("nan"),
        discomfort=frac(steps < DISCOMFORT_DISTANCE),
        intrusion_intimate=frac(steps < INTIMATE_DISTANCE),
        intrusion_personal=frac(steps < PERSONAL_DISTANCE),
        prediction_intrusion=frac(intr[1:]),
        jerk=mean_jerk(robot, dt),
        heading_change=heading_change(robot, dt),
    )


def aggregate_navigation(episodes: Sequence[NavEpisodeMetrics], z: float = 1.96) -> dict[str, float]:
    """Summary over episodes: for each rate (success, collision, collision_human, collision_obstacle,
    timeout, stalled) ``<rate>``, ``<rate>_lo``, ``<rate>_hi`` (Wilson, z); means of the other
    metrics (``time_to_goal`` and ``path_efficiency`` over successes only, nan when none; the others
    over all episodes, ignoring non-finite values such as the inf clearance of an empty scene);
    ``episodes``."""
    n = len(episodes)
    out: dict[str, float] = {"episodes": float(n)}
    counts = {
        "success": sum(e.outcome == "success" for e in episodes),
        "collision": sum(e.outcome == "collision" for e in episodes),
        "collision_human": sum(e.outcome == "collision" and e.collision_kind == "human" for e in episodes),
        "collision_obstacle": sum(e.outcome == "collision" and e.collision_kind == "obstacle" for e in episodes),
        "timeout": sum(e.outcome == "timeout" for e in episodes),
        "stalled": sum(e.stalled for e in episodes),
    }
    for name, k in counts.items():
        lo, hi = wilson_interval(int(k), n, z)
        out[name], out[f"{name}_lo"], out[f"{name}_hi"] = (k / n if n else float("nan")), lo, hi
    for name in ("time_to_goal", "path_length", "path_efficiency", "spl", "min_clearance",
                 "min_obstacle_clearance", "discomfort", "intrusion_intimate", "intrusion_personal",
                 "prediction_intrusion", "jerk", "heading_change"):
        values = np.array([getattr(e, name) for e in episodes], dtype=np.float64)
        values = values[np.isfinite(values)]
        out[name] = float(values.mean()) if len(values) else float("nan")
    return out
