"""The Predictor protocol: what every predictor (baselines and TrajICL) implements."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from testbed.data.windows import WindowSet

__all__ = ["Predictor", "check_inputs"]


@runtime_checkable
class Predictor(Protocol):
    """Predicts K futures for every observed pedestrian, in the world frame.

    k: number of modes K.
    predict(past, mask): past ``(N, T_OBS, 2)`` world [m], mask ``(N, T_OBS)`` bool (True = observed)
        -> ``(N, K, T_PRED, 2)`` world [m]. Each predictor documents what it returns for a
        pedestrian with no observed step (the baselines return zeros).
    observe(windows): completed windows (past and future observed) for the example pool.
    reset(): forget the pool.
    """

    k: int

    def predict(self, past: np.ndarray, mask: np.ndarray) -> np.ndarray: ...

    def observe(self, windows: WindowSet) -> None: ...

    def reset(self) -> None: ...


def check_inputs(past: np.ndarray, mask: np.ndarray, t_obs: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Validate and convert ``predict`` inputs -> (past float64 (N, T, 2), mask bool (N, T))."""
    past = np.asarray(past, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if past.ndim != 3 or past.shape[-1] != 2:
        raise ValueError(f"predict: past has shape {past.shape}, expected (N, T_OBS, 2)")
    if mask.shape != past.shape[:2]:
        raise ValueError(f"predict: mask has shape {mask.shape}, expected {past.shape[:2]}")
    if t_obs is not None and past.shape[1] != t_obs:
        raise ValueError(f"predict: past has {past.shape[1]} steps, expected T_OBS={t_obs}")
    if not np.isfinite(past[mask]).all():
        raise ValueError("predict: non-finite positions where mask is True")
    return np.where(mask[..., None], past, 0.0), mask
