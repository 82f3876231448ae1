"""Grids over a scene: occupancy rasterisation, signed clearance and continuous lookups.

The static map of a scene is rasterised here only: the scene validator, the router, the
simulator's clearance field, the env's planning map and the agents' map knowledge all take their
occupancy rasters from :func:`occupancy_grid` / :func:`conservative_occupancy` and their signed
clearance from :func:`signed_clearance`. A raster is built once per (scene, resolution, inflation)
and shared (the arrays are read-only); scenes are frozen, so a cached raster never goes stale.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely

from testbed import compiled_kernels

if TYPE_CHECKING:  # geometry works on any scene-like object and sits below the scene package
    from testbed.scene.model import Scene

__all__ = ["Grid", "occupancy_grid", "conservative_occupancy", "signed_clearance", "free_space"]


@dataclass(frozen=True)
class Grid:
    """A regular grid of square cells covering the scene bounds.

    origin: world position [m] of the lower-left corner of cell (0, 0).
    resolution: cell edge [m].
    shape: (ny, nx); arrays on the grid are indexed ``[iy, ix]``.
    """

    origin: tuple[float, float]
    resolution: float
    shape: tuple[int, int]

    def cell_centers(self) -> np.ndarray:
        """World positions of all cell centres, ``(ny, nx, 2)`` [m]."""
        ny, nx = self.shape
        xs = self.origin[0] + (np.arange(nx) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(ny) + 0.5) * self.resolution
        gx, gy = np.meshgrid(xs, ys)
        return np.stack([gx, gy], axis=-1)

    def to_index(self, points: np.ndarray) -> np.ndarray:
        """Cell index ``(iy, ix)`` of each point, ``(n, 2)`` int, clipped into the grid."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        ix = np.floor((points[:, 0] - self.origin[0]) / self.resolution).astype(np.int64)
        iy = np.floor((points[:, 1] - self.origin[1]) / self.resolution).astype(np.int64)
        ny, nx = self.shape
        return np.stack([np.clip(iy, 0, ny - 1), np.clip(ix, 0, nx - 1)], axis=-1)

    def sample(self, field: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of ``field`` ``(ny, nx, ...)`` at ``points`` ``(n, 2)`` [m].

        Values are taken at cell centres; points outside the grid get the nearest edge value.
        Returns ``(n, ...)``. A 2-D float64 field at finite points runs as a numba kernel when
        available (the same doubles; :mod:`testbed.compiled_kernels`, switch ``TESTBED_GEOMETRY_NUMBA``):
        the planners look up their maps thousands of times per decision.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        kernels = compiled_kernels.load("testbed.geometry_kernels", "TESTBED_GEOMETRY_NUMBA")
        if kernels is not None and field.ndim == 2 and field.dtype == np.float64 and np.isfinite(points).all():
            out = np.empty(len(points))
            kernels.bilinear(np.ascontiguousarray(field), float(self.origin[0]), float(self.origin[1]),
                             float(self.resolution), np.ascontiguousarray(points), out)
            return out
        return self._sample_numpy(field, points)

    def _sample_numpy(self, field: np.ndarray, points: np.ndarray) -> np.ndarray:
        """:meth:`sample` in numpy (``points`` ``(n, 2)`` float)."""
        ny, nx = self.shape
        fx = (points[:, 0] - self.origin[0]) / self.resolution - 0.5
        fy = (points[:, 1] - self.origin[1]) / self.resolution - 0.5
        fx = np.clip(fx, 0.0, nx - 1.0)
        fy = np.clip(fy, 0.0, ny - 1.0)
        x0 = np.minimum(np.floor(fx).astype(np.int64), max(nx - 2, 0))
        y0 = np.minimum(np.floor(fy).astype(np.int64), max(ny - 2, 0))
        x1 = np.minimum(x0 + 1, nx - 1)
        y1 = np.minimum(y0 + 1, ny - 1)
        tx = fx - x0
        ty = fy - y0
        extra = (slice(None),) + (None,) * (field.ndim - 2)
        tx, ty = tx[extra], ty[extra]
        return (
            field[y0, x0] * (1 - tx) * (1 - ty)
            + field[y0, x1] * tx * (1 - ty)
            + field[y1, x0] * (1 - tx) * ty
            + field[y1, x1] * tx * ty
        )


def free_space(scene: Scene):
    """The walkable area as one shapely geometry: bounds minus all obstacles."""
    return scene.bounds.to_shapely().difference(scene.obstacle_union())


def _bounds_grid(scene: Scene, resolution: float, caller: str) -> Grid:
    """The grid of ``resolution`` [m] cells covering the scene's bounds."""
    if resolution <= 0:
        raise ValueError(f"{caller}: resolution must be > 0, got {resolution}")
    b = scene.bounds
    nx = max(1, int(np.ceil(b.width / resolution)))
    ny = max(1, int(np.ceil(b.height / resolution)))
    return Grid((b.xmin, b.ymin), float(resolution), (ny, nx))


_RASTER_CACHE_SIZE = 64
"""Rasters kept (each holds its scene alive): enough for the scenes of a sweep's worker."""


def _shared(build):
    """Cache ``build(scene, resolution, inflate)`` per arguments; the returned array is read-only."""
    @functools.lru_cache(maxsize=_RASTER_CACHE_SIZE)
    def cached(scene, resolution: float, inflate: float):
        grid, occupied = build(scene, resolution, inflate)
        occupied.setflags(write=False)
        return grid, occupied

    @functools.wraps(build)
    def shared(scene, resolution: float = 0.1, inflate: float = 0.0) -> tuple[Grid, np.ndarray]:
        return cached(scene, float(resolution), float(inflate))

    return shared


@_shared
def occupancy_grid(scene: Scene, resolution: float = 0.1, inflate: float = 0.0) -> tuple[Grid, np.ndarray]:
    """Rasterise the obstacles of ``scene`` onto a grid over its bounds (shared, read-only).

    resolution: cell edge [m]. inflate: obstacles and the bounds' walls grow by this much [m]
    (e.g. a pedestrian radius, so that free cells are where a centre may go).
    Returns ``(grid, occupied)`` with ``occupied`` ``(ny, nx)`` bool, True where a cell centre lies
    within ``inflate`` of an obstacle or of the bounds' edge.
    """
    grid = _bounds_grid(scene, resolution, "occupancy_grid")
    b = scene.bounds
    centers = grid.cell_centers()
    x, y = centers[..., 0], centers[..., 1]
    occupied = (
        (x < b.xmin + inflate) | (x > b.xmax - inflate) | (y < b.ymin + inflate) | (y > b.ymax - inflate)
    )
    obstacles = scene.obstacle_union()
    if not obstacles.is_empty:
        shape = obstacles.buffer(inflate) if inflate > 0 else obstacles
        shapely.prepare(shape)
        occupied |= shapely.contains_xy(shape, x, y)
    return grid, occupied


@_shared
def conservative_occupancy(scene: Scene, resolution: float = 0.1, inflate: float = 0.0) -> tuple[Grid, np.ndarray]:
    """:func:`occupancy_grid` that resolves every obstacle, however thin: a cell is occupied when its
    centre lies within ``inflate`` of an obstacle or of the bounds' edge (as there) *or* when an
    obstacle touches the cell at all (its closed square). A wall thinner than a cell therefore still
    leaves an unbroken line of occupied cells, which no 4- or 8-connected path can cross; the coarse
    grids of large scenes may close gaps narrower than about a cell, never open a wall. Returns
    ``(grid, occupied)`` as :func:`occupancy_grid` does.

    Work: each obstacle is rasterised on the window of cells around its bounding box (no union of
    all obstacles), so the cost is the sum of those windows plus one exact box test per cell near
    an outline.
    """
    grid = _bounds_grid(scene, resolution, "conservative_occupancy")
    b = scene.bounds
    ny, nx = grid.shape
    res = grid.resolution
    xs = b.xmin + (np.arange(nx) + 0.5) * res
    ys = b.ymin + (np.arange(ny) + 0.5) * res
    occupied = ((xs[None, :] < b.xmin + inflate) | (xs[None, :] > b.xmax - inflate)
                | (ys[:, None] < b.ymin + inflate) | (ys[:, None] > b.ymax - inflate))
    half = 0.5 * res
    # cells an obstacle touches have their centre within half a diagonal of it; the polygonal buffer
    # is widened by 1 / cos(pi / 16) so that its chords lie outside that round offset
    reach = half * np.sqrt(2.0) / np.cos(np.pi / 16)
    for obstacle in scene.obstacles:
        geom = obstacle.to_shapely()
        x0, y0, x1, y1 = geom.bounds
        margin = max(inflate, reach) + res
        ix0, ix1 = np.searchsorted(xs, [x0 - margin, x1 + margin])
        iy0, iy1 = np.searchsorted(ys, [y0 - margin, y1 + margin])
        if ix0 >= ix1 or iy0 >= iy1:
            continue
        wx, wy = np.meshgrid(xs[ix0:ix1], ys[iy0:iy1])
        window = occupied[iy0:iy1, ix0:ix1]  # a view: written in place
        grown = geom.buffer(inflate) if inflate > 0 else geom
        shapely.prepare(grown)
        window |= shapely.contains_xy(grown, wx, wy)
        near = geom.buffer(reach, quad_segs=4)
        shapely.prepare(near)
        cy, cx = np.nonzero(~window & shapely.contains_xy(near, wx, wy))
        if cy.size:
            px, py = wx[cy, cx], wy[cy, cx]
            shapely.prepare(geom)
            touched = shapely.intersects(geom, shapely.box(px - half, py - half, px + half, py + half))
            window[cy[touched], cx[touched]] = True
    return grid, occupied


def signed_clearance(occupied: np.ndarray, resolution: float) -> np.ndarray:
    """Signed distance [m] ``(ny, nx)`` from each cell centre to the occupied/free boundary of a
    raster: positive in free cells, negative in occupied ones (cell-centre distance transform, half
    a cell taken off, so that a free cell next to an obstacle reads about half a cell). 1e3 where
    there is no boundary (nothing or everything occupied)."""
    from scipy import ndimage

    occupied = np.asarray(occupied, bool)
    if not occupied.any():
        return np.full(occupied.shape, 1e3)
    out = ndimage.distance_transform_edt(~occupied) * resolution
    inside = (ndimage.distance_transform_edt(occupied) * resolution if (~occupied).any()
              else np.full(occupied.shape, 1e3))
    return np.where(occupied, -inside + 0.5 * resolution, out - 0.5 * resolution)
