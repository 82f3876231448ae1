"""Compiled kernels of the simulator (optional, with numba): the same results as the numpy code.

At a few hundred people the simulator's numpy code spends most of its time in the overhead of
small array calls. When numba is installed (``pip install numba``, the ``fast`` extra) its two
hottest parts run as compiled loops instead:

- :func:`pedestrian_pairs`, the pair forces of :func:`testbed.sim.steering.pedestrian_pair_forces`
  (about 45 array calls per substep in numpy);
- :func:`clearance_grid`, the bounds and grid part of :meth:`testbed.sim.clearance.ClearanceField.clearance`.

Every operation is the one numpy performs, in the same order, on the same doubles: IEEE adds,
multiplies, divides and square roots are exactly rounded, and numba contracts nothing into fused
multiply-adds unless asked to; ``np.minimum`` / ``np.maximum`` keep numpy's answers (the second
operand on a tie, NaN passed on), ``argmin`` its first minimum, float to int conversion its
truncation; the exponential stays numpy's own (a compiled ``exp`` may round differently), and
per-pedestrian sums add the pairs' terms in ``np.bincount``'s order. So the results are identical
bytes, which ``tests/test_sim_compiled.py`` checks against the numpy code.

Off with the environment variable ``TESTBED_SIM_NUMBA=0`` (or without numba): then the numpy code
runs. Compiled code is cached next to this module (``__pycache__``), so only the first run
compiles (about two seconds).
"""

from __future__ import annotations

import os

import numpy as np

try:
    import numba
except ImportError:  # the numpy kernel runs
    numba = None

__all__ = ["available", "pedestrian_pairs", "clearance_grid"]


def available() -> bool:
    """Whether the compiled kernels are used (numba importable and ``TESTBED_SIM_NUMBA`` not ``0``)."""
    return numba is not None and os.environ.get("TESTBED_SIM_NUMBA", "1").strip() != "0"


def pedestrian_pairs(nl, x: np.ndarray, v: np.ndarray, heading: np.ndarray, p) -> np.ndarray:
    """:func:`testbed.sim.steering.pedestrian_pair_forces` compiled (call only when :func:`available`);
    ``(n, 2)`` [m/s^2]. nl: the :class:`~testbed.sim.steering.NeighbourList`; x, v, heading
    ``(n, 2)``; p: :class:`~testbed.sim.steering.SocialForceParams`."""
    n, k = nl.n, len(nl.ped_i)
    x = np.ascontiguousarray(x, dtype=np.float64)
    v = np.ascontiguousarray(v, dtype=np.float64)
    heading = np.ascontiguousarray(heading, dtype=np.float64)
    _, w = nl.workspace.views(k)
    b = w[0]
    _exponent(x, v, nl.pair_index, k, nl.scaled_radius_sum(p.ped_range), float(p.anticipation),
              p.anticipation > 0, -0.5 / p.ped_range, b)
    np.exp(b, out=b)  # numpy's exponential, as in the numpy kernel
    lam = p.anisotropy
    half = 0.5 * (1 - lam) * p.ped_strength
    base = (lam + 0.5 * (1 - lam)) * p.ped_strength
    sides = nl.pair_sides if nl.pair_sides is not None else _NO_SIDES
    acc = np.empty((n, 2))
    _forces(x, heading, nl.pair_index, k, b, float(p.cutoff), half, base, p.evasion > 0,
            -p.evasion * p.ped_strength, sides, nl.pair_sides is not None, w[1:3], acc)
    return acc


_NO_SIDES = np.ones((2, 0))


def clearance_grid(points: np.ndarray, box: tuple, cells: tuple, field: np.ndarray, exact_within: float):
    """The bounds and grid part of :meth:`~testbed.sim.clearance.ClearanceField.clearance` (call
    only when :func:`available`) for ``points`` ``(n, 2)`` (C-contiguous float64): box = (xmin, ymin,
    xmax, ymax) [m], cells = (origin x, y [m], inverse resolution [1/m], cells along x, y), field
    ``(ny * nx, 3)`` grid clearance and normal. Returns (distance ``(n,)``, normal ``(n, 2)``,
    grid rows ``(n, 3)``, near ``(k,)``: the points whose grid clearance is below ``exact_within``,
    left at their bounds values for the caller to refine and merge), or None when some point is
    not finite or beyond 1e15 m (the numpy path handles those)."""
    n = len(points)
    dist = np.empty(n)
    normals = np.empty((n, 2))
    sampled = np.empty((n, 3))
    near = np.empty(n, np.intp)
    k = _clearance_grid(points, box[0], box[1], box[2], box[3], cells[0], cells[1], cells[2], cells[3],
                        cells[4], field, exact_within, dist, normals, sampled, near)
    if k < 0:
        return None
    return dist, normals, sampled, near[:k]

if numba is not None:
    _jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")

    @_jit
    def _minimum(a, b):  # np.minimum: a if smaller, NaN passed on, else (ties too) b
        return a if (a < b or a != a) else b

    @_jit
    def _maximum(a, b):  # np.maximum: a if larger, NaN passed on, else (ties too) b
        return a if (a > b or a != a) else b

    @_jit
    def _exponent(x, v, pair_index, k, scaled_radius_sum, anticipation, anticipate, scale, out):
        """The repulsion's exponent per pair (before the exponential), into ``out`` ``(k,)``."""
        for e in range(k):
            i = pair_index[e]
            j = pair_index[k + e]
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            d2 = v[i, 0] * anticipation - v[j, 0] * anticipation  # -y = (v_i - v_j) * anticipation
            d3 = v[i, 1] * anticipation - v[j, 1] * anticipation
            dist = np.sqrt(d0 * d0 + d1 * d1)
            y2 = d2 * d2 + d3 * d3
            e0 = d0 + d2
            e1 = d1 + d3
            b = np.sqrt(e0 * e0 + e1 * e1)
            b = b + dist
            if anticipate:
                b = b * b
                b = b - y2
                b = np.sqrt(_maximum(b, 0.0))
            b = b * scale
            b = b + scaled_radius_sum[e]
            out[e] = _minimum(b, 0.0)

    @_jit
    def _forces(x, heading, pair_index, k, mag_in, cutoff, half, base, evade, evasion_scale, sides, sided,
               scratch, acc):
        """Forces of the pairs summed per pedestrian into ``acc`` ``(n, 2)``: side i's terms in pair
        order, then side j's (``np.bincount`` over ``pair_index`` = ped_i then ped_j)."""
        n = acc.shape[0]
        for a in range(n):
            acc[a, 0] = 0.0
            acc[a, 1] = 0.0
        for e in range(k):
            i = pair_index[e]
            j = pair_index[k + e]
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            dist = np.sqrt(d0 * d0 + d1 * d1)
            mag = mag_in[e] * (1.0 if dist <= cutoff else 0.0)
            dist = _maximum(dist, 1e-9)
            u0 = d0 / dist
            u1 = d1 / dist
            hxi, hyi = heading[i, 0], heading[i, 1]
            hxj, hyj = heading[j, 0], heading[j, 1]
            cos_i = -(hxi * u0 + hyi * u1)  # j ahead of i: > 0
            cos_j = hxj * u0 + hyj * u1  # i ahead of j: > 0
            w_i = cos_i * half + base
            w_j = cos_j * -half + -base
            w_i = w_i * mag
            w_j = w_j * mag
            fxi = u0 * w_i
            fxj = u0 * w_j
            fyi = u1 * w_i
            fyj = u1 * w_j
            if evade:
                side = _minimum(hxi * hxj + hyi * hyj, 0.0)
                ahead = _minimum(cos_i, cos_j)
                side = side * (1.0 if ahead > 0.0 else 0.0)
                side = side * mag
                side = side * evasion_scale
                side_i = side
                side_j = side
                if sided:
                    side_i = side * sides[0, e]
                    side_j = side * sides[1, e]
                fxi = fxi + hyi * side_i
                fxj = fxj + hyj * side_j
                fyi = fyi - hxi * side_i
                fyj = fyj - hxj * side_j
            acc[i, 0] += fxi
            acc[i, 1] += fyi
            scratch[0, e] = fxj
            scratch[1, e] = fyj
        for e in range(k):
            j = pair_index[k + e]
            acc[j, 0] += scratch[0, e]
            acc[j, 1] += scratch[1, e]


    @_jit
    def _clearance_grid(p, lo_x, lo_y, hi_x, hi_y, gx0, gy0, inv, cells_x, cells_y, field, exact_within,
                        dist, normals, sampled, near):
        """Bounds edge (gaps left, right, bottom, top; the first of equal ones) and grid cell per
        point; the grid value where it is closer, except for the near ones (listed in ``near``).
        Returns how many are near, or -1 for points the numpy path must take."""
        k = 0
        for a in range(p.shape[0]):
            x = p[a, 0]
            y = p[a, 1]
            if not (abs(x) < 1e15 and abs(y) < 1e15):  # NaN too
                return -1
            d = x - lo_x
            nx, ny = 1.0, 0.0
            g = hi_x - x
            if g < d:
                d, nx, ny = g, -1.0, 0.0
            g = y - lo_y
            if g < d:
                d, nx, ny = g, 0.0, 1.0
            g = hi_y - y
            if g < d:
                d, nx, ny = g, 0.0, -1.0
            ix = int((x - gx0) * inv)  # numpy's astype(int64): truncation
            iy = int((y - gy0) * inv)
            ix = min(max(ix, 0), cells_x - 1)
            iy = min(max(iy, 0), cells_y - 1)
            row = iy * cells_x + ix
            d_obs = field[row, 0]
            sampled[a, 0] = d_obs
            sampled[a, 1] = field[row, 1]
            sampled[a, 2] = field[row, 2]
            if d_obs < exact_within:
                near[k] = a
                k += 1
            elif d_obs < d:
                d, nx, ny = d_obs, field[row, 1], field[row, 2]
            dist[a] = d
            normals[a, 0] = nx
            normals[a, 1] = ny
        return k
