"""Metrics, one definition each.

Prediction (this section): displacement errors of K predicted futures against the true future.
Navigation metrics live in their own section below (added separately).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "displacement",
    "min_ade",
    "min_fde",
    "min_ade_fde",
    "ranked_ade",
    "ranked_fde",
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
# Navigation metrics (added separately; keep prediction metrics above)
# ============================================================================================
