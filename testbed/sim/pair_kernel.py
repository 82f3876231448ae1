"""Compiled pedestrian pair kernel (optional, with numba): the same result as the numpy one.

:func:`testbed.sim.steering.pedestrian_pair_forces` is the simulator's innermost loop; in numpy it costs
about 45 array calls per substep, most of their time call overhead at a few thousand pairs. When
numba is installed (``pip install numba``, the ``fast`` extra) the same arithmetic runs as two
compiled loops: every operation is the one numpy performs, in the same order, on the same
doubles (IEEE adds, multiplies, divides and square roots are exactly rounded, and numba contracts
nothing into fused multiply-adds unless asked to), ``np.minimum`` / ``np.maximum`` keep numpy's
answers (the second operand on a tie, NaN passed on), the exponential in between stays numpy's
own (a compiled ``exp`` may round differently), and the per-pedestrian sums add the pairs' terms in
``np.bincount``'s order. So the forces are identical bytes, which ``tests/test_sim_pair_kernel.py``
checks against the numpy kernel.

Off with the environment variable ``TESTBED_SIM_NUMBA=0`` (or without numba): then the numpy
kernel runs. Compiled code is cached next to this module (``__pycache__``), so only the first run
compiles (about a second).
"""

from __future__ import annotations

import os

import numpy as np

try:
    import numba
except ImportError:  # the numpy kernel runs
    numba = None

__all__ = ["available", "pedestrian_pairs"]


def available() -> bool:
    """Whether the compiled kernel is used (numba importable and ``TESTBED_SIM_NUMBA`` not ``0``)."""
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

