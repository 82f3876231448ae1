"""Signed distance to the nearest obstacle or bounds wall, with the outward normal.

Used by the wall force and wall guard of the steering, by spawning (is this spot free?) and by the
robot's collision query. Far from obstacles, distances come from a Euclidean distance transform of
the obstacle raster (the value of the cell a point lies in: accurate to about a cell); points
closer than ``exact_within`` are refined with the exact nearest point on the obstacle outlines
(shapely), and the bounds' edges are always exact.
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from testbed.geometry import Grid, occupancy_grid, signed_clearance
from testbed.scene import Scene
import testbed.sim.compiled as compiled_kernels

__all__ = ["ClearanceField", "exact_clearance"]


class ClearanceField:
    """Signed clearance [m] from the nearest obstacle surface (negative inside) and its normal.

    resolution: grid cell [m]; coarsened automatically so the grid stays under ``max_cells``.
    exact_within: points whose grid clearance is below this [m] get the exact distance.
    """

    def __init__(self, scene: Scene, resolution: float = 0.05, max_cells: int = 2_000_000,
                 exact_within: float = 0.6):
        b = scene.bounds
        self.exact_within = exact_within
        union = scene.obstacle_union()
        self._union = union
        self._outline = union.boundary if not union.is_empty else None
        if self._outline is not None:
            shapely.prepare(union)
            shapely.prepare(self._outline)
        resolution = max(resolution, float(np.sqrt(b.area / max_cells)))
        self.bounds = b
        self._lo = np.array([b.xmin, b.ymin])
        self._hi = np.array([b.xmax, b.ymax])
        self._box = (float(b.xmin), float(b.ymin), float(b.xmax), float(b.ymax))
        self.has_obstacles = len(scene.obstacles) > 0
        grid, occupied = occupancy_grid(scene, resolution, 0.0)
        self.grid = grid
        res = grid.resolution
        ny, nx = grid.shape
        self._cells = (float(grid.origin[0]), float(grid.origin[1]), 1.0 / grid.resolution, int(nx), int(ny))
        """Grid origin x, y [m], inverse resolution [1/m] and cells along x, y (for the Python-float path)."""
        if self.has_obstacles and occupied.any():
            signed = signed_clearance(occupied, res)
            gy, gx = np.gradient(signed, res)
            normal = np.stack([gx, gy], axis=-1)
            norm = np.linalg.norm(normal, axis=-1, keepdims=True)
            normal = np.divide(normal, norm, out=np.zeros_like(normal), where=norm > 1e-12)
            # Queries renormalise the normals they return; for grid values that is done here, once.
            nn = np.sqrt(normal[..., 0] * normal[..., 0] + normal[..., 1] * normal[..., 1])
            normal /= np.maximum(nn, 1e-12)[..., None]
            self._field = np.concatenate([signed[..., None], normal], axis=-1)  # (ny, nx, 3)
            """Grid clearance [m] and the normal a query returns for it, ``(ny, nx, 3)``."""
            self._field_flat = self._field.reshape(-1, 3)
            self._cell_index = _CellIndex(grid)
        else:
            self.has_obstacles = False
            self._field = None

    def clearance(self, points: np.ndarray, compiled: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance [m] ``(n,)`` from ``points`` ``(n, 2)`` to the nearest obstacle or bounds
        edge (negative inside), and the unit normal pointing away from it ``(n, 2)``.

        compiled: None uses :mod:`testbed.sim.compiled` for the bounds and grid part of many points
        when numba is available, False never (the same bytes either way)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        n = len(p)
        if n <= _FEW:
            few = self._clearance_few(p)
            if few is not None:
                return few
        if self.has_obstacles and n and compiled is not False and compiled_kernels.available():
            out = compiled_kernels.clearance_grid(np.ascontiguousarray(p), self._box, self._cells, self._field_flat,
                                                  self.exact_within)
            if out is not None:
                dist, normals, sampled, near = out
                if near.size:  # refined, then the nearer of them and the bounds edge, as below
                    self._refine(p, near, sampled)
                    d_near = sampled[near, 0]
                    closer = near[d_near < dist[near]]
                    dist[closer] = sampled[closer, 0]
                    normals[closer] = sampled[closer, 1:]
                return dist, normals
        # Nearest bounds edge: gaps to the left, right, bottom, top edges (ties in that order).
        gaps = np.empty((n, 4))
        np.subtract(p, self._lo, out=gaps[:, 0::2])
        np.subtract(self._hi, p, out=gaps[:, 1::2])
        edge = gaps.argmin(axis=1)
        dist = gaps[np.arange(n), edge]
        normals = _EDGE_NORMALS.take(edge, axis=0)
        if self.has_obstacles and n:
            sampled = self._cell_index.take(self._field_flat, p)
            d_obs = sampled[:, 0]
            near = (d_obs < self.exact_within).nonzero()[0]
            if near.size:
                self._refine(p, near, sampled)
            closer = d_obs < dist
            np.copyto(dist, d_obs, where=closer)
            np.copyto(normals, sampled[:, 1:], where=closer[:, None])
        return dist, normals

    def _refine(self, p: np.ndarray, near: np.ndarray, sampled: np.ndarray) -> None:
        """Exact clearance and renormalised normal into ``sampled[near]`` (rows: clearance, normal)
        for the points ``p[near]`` that the grid puts within ``exact_within`` of an obstacle."""
        if near.size > _FEW:
            d_near, n_near = self._exact(p[near])
            nn = np.sqrt(n_near[:, 0] * n_near[:, 0] + n_near[:, 1] * n_near[:, 1])
            sampled[near, 0] = d_near
            sampled[near, 1:] = n_near / np.maximum(nn, 1e-12)[:, None]
        else:  # the usual few: the same arithmetic in Python floats
            q = p[near]
            nearest = shapely.get_coordinates(shapely.shortest_line(self._outline, shapely.points(q)))
            inside = shapely.contains_xy(self._union, q[:, 0], q[:, 1]).tolist()
            sampled[near] = [_exact_floats(x, y, qx, qy, k_in) for (x, y), (qx, qy), k_in
                             in zip(q.tolist(), nearest[0::2].tolist(), inside)]

    def _clearance_few(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`clearance` of a few points ``(n, 2)`` with Python floats (the same operations in
        the same order, so the same results; numpy's per-call cost dominates at this size).
        None for points far outside the bounds or not finite (the array path handles those)."""
        lo_x, lo_y, hi_x, hi_y = self._box
        dists, normals = [], []
        for x, y in p.tolist():
            if not (lo_x - _FAR < x < hi_x + _FAR and lo_y - _FAR < y < hi_y + _FAR):
                return None
            d, e = x - lo_x, 0  # the nearest bounds edge, first of ties: left, right, bottom, top
            g = hi_x - x
            if g < d:
                d, e = g, 1
            g = y - lo_y
            if g < d:
                d, e = g, 2
            g = hi_y - y
            if g < d:
                d, e = g, 3
            nx, ny = _EDGE_NORMAL_TUPLES[e]
            if self.has_obstacles:
                gx0, gy0, inv, cells_x, cells_y = self._cells
                ix = min(max(int((x - gx0) * inv), 0), cells_x - 1)
                iy = min(max(int((y - gy0) * inv), 0), cells_y - 1)
                d_obs, ox, oy = self._field_flat[iy * cells_x + ix].tolist()
                if d_obs < self.exact_within:
                    line = shapely.shortest_line(self._outline, shapely.points(x, y))
                    (qx, qy), _ = shapely.get_coordinates(line).tolist()
                    d_obs, ox, oy = _exact_floats(x, y, qx, qy, bool(shapely.contains_xy(self._union, x, y)))
                if d_obs < d:
                    d, nx, ny = d_obs, ox, oy
            dists.append(d)
            normals.append((nx, ny))
        return np.array(dists, float), np.array(normals, float).reshape(-1, 2)

    def _exact(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact signed distance ``(k,)`` and outward normal ``(k, 2)`` to the obstacle outlines."""
        lines = shapely.shortest_line(self._outline, shapely.points(p))
        nearest = shapely.get_coordinates(lines).reshape(-1, 2, 2)[:, 0]
        away = p - nearest
        d = np.sqrt(away[:, 0] * away[:, 0] + away[:, 1] * away[:, 1])
        inside = shapely.contains_xy(self._union, p[:, 0], p[:, 1])
        sign = np.where(inside, -1.0, 1.0)
        normal = away * (sign / np.maximum(d, 1e-12))[:, None]
        return sign * d, normal


_EDGE_NORMALS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
"""Inward normals of the bounds' left, right, bottom and top edges."""
_EDGE_NORMAL_TUPLES = tuple(map(tuple, _EDGE_NORMALS.tolist()))
_FEW = 8  # up to this many points, :meth:`ClearanceField.clearance` works on Python floats
_FAR = 1e6  # [m]: the Python-float path takes points up to this far outside the bounds


def _exact_floats(x: float, y: float, qx: float, qy: float, inside: bool) -> tuple[float, float, float]:
    """Signed distance [m] and the renormalised outward normal of point (x, y) whose nearest
    outline point is (qx, qy): :meth:`ClearanceField._exact` and the renormalisation in
    :meth:`ClearanceField.clearance`, the same operations in Python floats."""
    ax, ay = x - qx, y - qy
    d = math.sqrt(ax * ax + ay * ay)
    sign = -1.0 if inside else 1.0
    scale = sign / max(d, 1e-12)
    ox, oy = ax * scale, ay * scale
    nn = max(math.sqrt(ox * ox + oy * oy), 1e-12)
    return sign * d, ox / nn, oy / nn


class _CellIndex:
    """Cell lookup on a grid: for ``points`` ``(n, 2)`` [m] (clamped into the grid), the rows of a
    flattened ``(ny * nx, C)`` field. Used only beyond ``exact_within``, where the wall force is weak
    and half a cell of error does not matter."""

    def __init__(self, grid: Grid) -> None:
        ny, nx = grid.shape
        self.origin = np.asarray(grid.origin, float)
        self.inverse = 1.0 / grid.resolution
        self.last = np.array([nx - 1, ny - 1], np.int64)
        self.stride = np.array([1, nx], np.int64)

    def take(self, field: np.ndarray, points: np.ndarray) -> np.ndarray:
        """``field``'s rows at ``points``, a new ``(n, C)`` array."""
        f = points - self.origin
        f *= self.inverse
        cell = f.astype(np.int64)
        np.maximum(cell, 0, out=cell)
        np.minimum(cell, self.last, out=cell)
        return field.take(cell @ self.stride, axis=0)


def exact_clearance(scene: Scene, points: np.ndarray) -> np.ndarray:
    """Exact signed distance [m] ``(n,)`` from ``points`` ``(n, 2)`` to the nearest obstacle surface
    or bounds edge (negative inside an obstacle or outside the bounds). Slower than the grid; for checks."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    b = scene.bounds
    dist = np.minimum.reduce([p[:, 0] - b.xmin, b.xmax - p[:, 0], p[:, 1] - b.ymin, b.ymax - p[:, 1]])
    if scene.obstacles and len(p):
        union = scene.obstacle_union()
        shapely.prepare(union)
        pts = shapely.points(p)
        d = shapely.distance(union, pts)
        inside = shapely.contains_xy(union, p[:, 0], p[:, 1])
        if inside.any():
            d = np.where(inside, -shapely.distance(union.boundary, pts), d)
        dist = np.minimum(dist, d)
    return dist
