"""The futures the MPC plans against: a predictor's modes made ready for scoring, and each mode's
share of its person's expected collisions.

:func:`planning_modes` takes the modes ``(n, K, L, 2)`` [m] a predictor gave for the n relevant
people and returns those the planner scores over its horizon H (steps of the robot's ``dt``):
continued past L at constant velocity if asked (``MPCConfig.extrapolate``), K identical modes (the
oracle) as one, drawn towards their mean (``mode_shrink``) and led by a constant-velocity mode
(``cv_mode``). :func:`mode_shares` then says how a person's modes share its risk: 1/K each (None),
by kernel density (``mode_weights="density"``), without the modes that run into a wall
(``wall_modes="drop"``), the constant-velocity mode taking its fixed share (``cv_mode_short`` for
the people just come into view). Both read an
:class:`agents.mpc.MPCConfig`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from agents.map_knowledge import NavigationField

if TYPE_CHECKING:
    from agents.mpc import MPCConfig

__all__ = ["continue_at_last_velocity", "has_cv_mode", "mode_shares", "planning_modes", "shrink_modes"]


def continue_at_last_velocity(pred: np.ndarray, now: np.ndarray, steps: int) -> np.ndarray:
    """Modes ``(n, K, L, 2)`` [m] continued to ``steps`` > L steps, each at the displacement of its
    last step (from ``now (n, 2)`` when L = 1)."""
    prev = pred[:, :, -2] if pred.shape[2] > 1 else now[:, None]
    v = pred[:, :, -1] - prev  # (n, K, 2) per step
    more = pred[:, :, -1:] + v[:, :, None] * np.arange(1, steps - pred.shape[2] + 1)[:, None]
    return np.concatenate([pred, more], axis=2)


def shrink_modes(pred: np.ndarray, factor: float) -> np.ndarray:
    """Modes ``(n, K, L, 2)`` [m] with each mode's offset from its person's mean mode scaled by
    ``factor`` (1: unchanged; 0: K copies of the mean)."""
    mean = pred.mean(axis=1, keepdims=True)
    return mean + factor * (pred - mean)


def has_cv_mode(cfg: MPCConfig) -> bool:
    """Whether the planner adds a constant-velocity mode 0 to predicted modes (some share > 0)."""
    return cfg.cv_mode > 0 or bool(cfg.cv_mode_short)


def planning_modes(pred: np.ndarray, now: np.ndarray, vel: np.ndarray, dt: float, cfg: MPCConfig) -> np.ndarray:
    """The modes ``(n, K', H, 2)`` [m] to score, from predicted modes ``pred (n, K, L, 2)``, the people's
    positions ``now (n, 2)`` [m] and velocities ``vel (n, 2)`` [m/s]: the first H = ``cfg.horizon``
    steps (ValueError when L < H and ``cfg.extrapolate`` is ``"none"``); K identical modes as one
    (K' = 1); otherwise each mode's offset from the person's mean mode scaled by ``cfg.mode_shrink``
    (0: the mean alone, K' = 1) and, with a constant-velocity share (:func:`has_cv_mode`) and K > 1,
    the constant-velocity extrapolation first (K' = K + 1, or 2 after a shrink to the mean)."""
    H = cfg.horizon
    pred = pred[:, :, :H]
    if pred.shape[2] < H and cfg.extrapolate == "velocity":
        pred = continue_at_last_velocity(pred, now, H)
    if pred.shape[2] < H:
        raise ValueError(f"PredictiveMPC: predictions cover {pred.shape[2]} steps, horizon is {H} "
                         f"(MPCConfig.extrapolate='velocity' continues them)")
    if len(pred) and np.ptp(pred, axis=1).max() < 1e-9:
        return pred[:, :1]  # identical modes (the oracle): evaluate once
    K = pred.shape[1]
    if K > 1 and cfg.mode_shrink != 1:
        pred = pred.mean(axis=1, keepdims=True) if cfg.mode_shrink == 0 else shrink_modes(pred, cfg.mode_shrink)
    if has_cv_mode(cfg) and K > 1:  # mode 0: constant velocity (see mode_shares)
        cv = now[:, None] + vel[:, None] * dt * np.arange(1, H + 1)[:, None]  # (n, H, 2)
        pred = np.concatenate([cv[:, None], pred], axis=1)
    return pred


def mode_shares(people: np.ndarray, cfg: MPCConfig, field: NavigationField | None = None,
                short: np.ndarray | None = None) -> np.ndarray | None:
    """Each (person, mode)'s share ``(n * K,)`` of its person's expected collisions and proximity (sums
    to 1 per person) for ``people (n, K, H+1, 2)`` [m] from :func:`planning_modes` (index 0 = now);
    None for 1/K each. With a constant-velocity mode (:func:`has_cv_mode`), mode 0 takes ``cv_mode``
    (``cv_mode_short`` where ``short (n,)``, the people just come into view, is True; None: nobody)
    and the predicted modes share the rest; ``wall_modes="drop"`` needs the static ``field``."""
    n, K = people.shape[:2]
    if not (has_cv_mode(cfg) and K > 1):
        return _predicted_shares(people, cfg, field)
    rest = _predicted_shares(people[:, 1:], cfg, field)
    rest = np.full((n, K - 1), 1.0 / (K - 1)) if rest is None else rest.reshape(n, K - 1)
    cv = np.full((n, 1), cfg.cv_mode)
    if cfg.cv_mode_short is not None and short is not None:
        cv[np.asarray(short, bool)] = cfg.cv_mode_short
    return np.concatenate([cv, (1 - cv) * rest], axis=1).reshape(n * K)


def _predicted_shares(people: np.ndarray, cfg: MPCConfig, field: NavigationField | None) -> np.ndarray | None:
    """The shares ``(n * K,)`` of predicted modes for ``mode_weights="density"`` and / or
    ``wall_modes="drop"`` (with the static ``field``); None for 1/K each."""
    n, K = people.shape[:2]
    drop = cfg.wall_modes == "drop" and field is not None and K > 1 and n > 0
    if (cfg.mode_weights != "density" and not drop) or K == 1:
        return None
    if cfg.mode_weights == "density":
        from testbed.predict.modes import mode_likelihoods

        w = mode_likelihoods(people[:, :, 1:], cfg.mode_bandwidth)  # (n, K)
    else:
        w = np.full((n, K), 1.0 / K)
    if drop:
        clear = field.clearance(people[:, :, 1:].reshape(-1, 2)).reshape(n, K, -1)
        ok = (clear >= cfg.mode_wall_clearance).all(axis=2)  # (n, K)
        ok[~ok.any(axis=1)] = True  # every mode runs into a wall: keep them all
        w = w * ok
        w = w / w.sum(axis=1, keepdims=True)
    return w.reshape(n * K)
