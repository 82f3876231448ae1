"""The numba kernel behind :meth:`testbed.geometry.Grid.sample` for 2-D rasters (imported only when
numba is installed; see :mod:`testbed.compiled_kernels`): the same IEEE operations, in the same order,
as the numpy code, so the same doubles."""

import numba
import numpy as np

__all__ = ["bilinear"]


@numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
def bilinear(field, ox, oy, res, points, out):
    """``out[i]``: :meth:`~testbed.geometry.Grid.sample` of the 2-D ``field`` ``(ny, nx)`` at finite
    ``points[i]`` for the grid of origin (ox, oy) and cell ``res`` [m]: the same operations in the
    same order."""
    ny, nx = field.shape
    xmax, ymax = max(nx - 2, 0), max(ny - 2, 0)
    for i in range(points.shape[0]):
        fx = (points[i, 0] - ox) / res - 0.5
        fy = (points[i, 1] - oy) / res - 0.5
        fx = min(max(fx, 0.0), nx - 1.0)
        fy = min(max(fy, 0.0), ny - 1.0)
        x0 = min(np.int64(np.floor(fx)), xmax)
        y0 = min(np.int64(np.floor(fy)), ymax)
        x1 = min(x0 + 1, nx - 1)
        y1 = min(y0 + 1, ny - 1)
        tx = fx - x0
        ty = fy - y0
        out[i] = (field[y0, x0] * (1 - tx) * (1 - ty) + field[y0, x1] * tx * (1 - ty)
                  + field[y1, x0] * (1 - tx) * ty + field[y1, x1] * tx * ty)
