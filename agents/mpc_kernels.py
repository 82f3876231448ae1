"""The numba kernel behind :func:`agents.motion.clearances` (imported only when numba is installed;
see :mod:`testbed.compiled_kernels`): the same IEEE operations, in the same order, as the numpy
code, so the same doubles (numba contracts nothing into fused multiply-adds unless asked to)."""

import numba
import numpy as np

__all__ = ["clearances"]


@numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
def clearances(x0, x1, p0, p1, r, far, out):
    """``out[i, j]``: the exact closest approach of robot i (x0 -> x1) and person j (p0 -> p1), both
    moving linearly over the step, less ``r[j]`` [m]; see :func:`agents.motion.clearances`. Pairs whose
    clearance is certainly above ``far`` (their start distance exceeds both strides plus
    ``r[j] + far``) get +inf without the exact test."""
    S, m = x0.shape[0], p0.shape[0]
    stride_p = np.empty(m)
    for j in range(m):
        a, b = p1[j, 0] - p0[j, 0], p1[j, 1] - p0[j, 1]
        stride_p[j] = np.sqrt(a * a + b * b) + r[j] + far
    for i in range(S):
        dx0 = x1[i, 0] - x0[i, 0]
        dx1 = x1[i, 1] - x0[i, 1]
        stride_x = np.sqrt(dx0 * dx0 + dx1 * dx1)
        for j in range(m):
            rx = x0[i, 0] - p0[j, 0]
            ry = x0[i, 1] - p0[j, 1]
            rr = rx * rx + ry * ry
            lim = stride_x + stride_p[j]
            if lim > 0.0 and rr > lim * lim * (1.0 + 1e-9) + 1e-12:  # |rel| - |u| > r + far: far apart
                out[i, j] = np.inf
                continue
            ux = dx0 - (p1[j, 0] - p0[j, 0])
            uy = dx1 - (p1[j, 1] - p0[j, 1])
            rd = rx * ux + ry * uy
            dd = ux * ux + uy * uy
            t = -rd / (dd if dd > 1e-12 else 1e-12)
            t = t if t > 0.0 else 0.0
            t = t if t < 1.0 else 1.0
            d = rr + t * (2.0 * rd + t * dd)
            out[i, j] = np.sqrt(d if d > 0.0 else 0.0) - r[j]
