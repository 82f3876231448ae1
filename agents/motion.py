"""Geometry the planners share: the exact closest approach of two linear motions, the descent
direction of a goal-distance field, a conservative filter of who can come within reach, the first
point per grid cell (the beam search's de-duplication).

Positions [m], steps of the robot's ``dt``; the MPC (:mod:`agents.mpc`) scores every sample against
every (person, mode) with :func:`clearances`; ORCA and the PPO policy follow
:func:`descent_direction` as their preferred direction.
"""

from __future__ import annotations

import numpy as np

from agents.map_knowledge import NavigationField
from testbed import compiled_kernels

__all__ = ["ReachFilter", "clearances", "descent_direction", "first_per_cell"]


class ReachFilter:
    """Which (person, mode) tracks ``P`` ``(M, H+1, 2)`` (contact radii ``rr`` ``(M,)``) can come within
    ``reach`` [m] of ``start`` ``(2,)`` during step h: a point of a step's segment is within half its
    length of an end, so tracks whose nearer end, less half the stride, stays beyond ``reach`` are
    out (a conservative bound: nothing in reach is dropped)."""

    def __init__(self, P: np.ndarray, rr: np.ndarray, start: np.ndarray):
        self.gap = np.linalg.norm(P - start, axis=-1) - rr[:, None]  # (M, H+1) surface gap to start
        self.half_stride = 0.5 * np.linalg.norm(np.diff(P, axis=1), axis=-1)  # (M, H)

    def __call__(self, h: int, reach: float) -> np.ndarray:
        """Indices of the tracks that may come within ``reach`` during step ``h`` (1-based)."""
        g = self.gap
        return np.flatnonzero(np.minimum(g[:, h - 1], g[:, h]) - self.half_stride[:, h - 1] < reach)


def clearances(x0: np.ndarray, x1: np.ndarray, p0: np.ndarray, p1: np.ndarray, r: np.ndarray,
                far: float = np.inf) -> np.ndarray:
    """Clearances ``(S, m)`` [m]: the smallest centre distance between robots moving x0 -> x1 ``(S, 2)``
    and people moving p0 -> p1 ``(m, 2)``, both linearly over the same interval (exact closest
    approach), less the contact distances ``r`` ``(m,)``. Compiled with numba (the same doubles) when
    available (:mod:`testbed.compiled_kernels`, switch ``TESTBED_MPC_NUMBA``); there, pairs whose
    clearance is certainly above ``far`` [m] may come back as +inf (callers only compare clearances
    with thresholds up to ``far``, so their costs are the same bytes either way)."""
    kernels = compiled_kernels.load("agents.mpc_kernels", "TESTBED_MPC_NUMBA")
    if kernels is not None:
        out = np.empty((len(x0), len(p0)))
        kernels.clearances(x0, x1, p0, p1, np.asarray(r, np.float64), float(far), out)
        return out
    # relative position rel = x0 - p0 and its change u = dx - dp over the step; the closest approach
    # is at t in [0, 1] minimising |rel + t u|^2 = rr + t (2 rd + t dd)
    dx, dp = x1 - x0, p1 - p0
    rx, ry = x0[:, 0, None] - p0[None, :, 0], x0[:, 1, None] - p0[None, :, 1]
    ux, uy = dx[:, 0, None] - dp[None, :, 0], dx[:, 1, None] - dp[None, :, 1]
    rr = rx * rx + ry * ry
    rd = rx * ux + ry * uy
    dd = ux * ux + uy * uy
    t = np.minimum(np.maximum(-rd / np.maximum(dd, 1e-12), 0.0), 1.0)
    return np.sqrt(np.maximum(rr + t * (2.0 * rd + t * dd), 0.0)) - r


def descent_direction(field: NavigationField, points: np.ndarray, goal: np.ndarray, h: float = 0.1) -> np.ndarray:
    """Unit directions ``(n, 2)`` down the goal-distance field at ``points`` ``(n, 2)`` (central
    differences of step ``h`` [m]); straight at the goal where the field is flat or the goal is near."""
    n = len(points)
    probes = np.concatenate([points + [h, 0], points - [h, 0], points + [0, h], points - [0, h]])
    d = field.goal_distance(probes).reshape(4, n)
    grad = np.stack([d[0] - d[1], d[2] - d[3]], -1) / (2 * h)
    norm = np.linalg.norm(grad, axis=1, keepdims=True)
    straight = goal - points
    sd = np.linalg.norm(straight, axis=1, keepdims=True)
    out = np.where(norm > 1e-6, -grad / np.maximum(norm, 1e-12), straight / np.maximum(sd, 1e-12))
    return np.where(sd < 1.0, straight / np.maximum(sd, 1e-12), out)


def first_per_cell(points: np.ndarray, cell: float) -> np.ndarray:
    """Indices, ascending, of the first of ``points`` ``(n, 2)`` [m] in each ``cell`` x ``cell`` square
    of the grid through the origin (|coordinate| / cell < 2**31)."""
    c = np.floor(points / cell).astype(np.int64)
    # one int64 key per cell: np.unique over rows (axis=0) sorts a structured view, ~10x slower
    _, first = np.unique((c[:, 0] << 32) + c[:, 1], return_index=True)
    return np.sort(first)
