"""What a planner knows about the static world: obstacle clearance and distance-to-goal fields.

Two sources, one interface (:class:`NavigationField`: ``goal_distance(points)``, ``clearance(points)``):

- :class:`MapKnowledge` (map knowledge, the usual assumption of a service robot that has a floor
  plan): built once from the scene's :class:`~testbed.env.StaticMap`. It knows the static
  obstacles everywhere and nothing about people. ``field(goal)`` gives the geodesic distance to the
  goal through the robot's free space (the env's own Dijkstra field, computed once per goal) and the
  exact-to-a-cell clearance raster. Planners using it do not get stuck behind obstacles.
- :class:`PatchField` (observation only): from the ``occupancy`` patch of one observation (C x C cells
  around the robot). Clearance from a distance transform of the patch (free beyond it), and a local
  distance-to-goal: Dijkstra through the patch's free cells (obstacles inflated by the robot radius)
  from its border, each border cell starting at its straight distance to the goal (when the goal is
  inside: from the free cells within two cells of it, at their straight distance). Beyond the patch, the straight distance. It can be trapped by
  obstacles larger than the patch (a local minimum), as any local planner.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import scipy.sparse as sp
import shapely
from scipy.sparse.csgraph import dijkstra

from testbed.geometry import Grid, occupancy_grid, signed_clearance

__all__ = ["NavigationField", "MapKnowledge", "PatchField"]


class NavigationField(Protocol):
    """Static-world costs for one goal."""

    def goal_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance to go [m] ``(n,)`` from ``points`` ``(n, 2)`` [m] (geodesic where known)."""

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance [m] ``(n,)`` from ``points`` ``(n, 2)`` to the nearest obstacle or wall surface
        (negative inside an obstacle)."""


class _GridField:
    """A goal-distance raster and a clearance raster on (possibly different) grids."""

    def __init__(self, goal_grid: Grid, goal_values: np.ndarray, clear_grid: Grid, clear_values: np.ndarray):
        self._gg, self._gv = goal_grid, goal_values
        self._cg, self._cv = clear_grid, clear_values

    def goal_distance(self, points: np.ndarray) -> np.ndarray:
        return self._gg.sample(self._gv, points)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        return self._cg.sample(self._cv, points)


class MapKnowledge:
    """Map knowledge from a :class:`~testbed.env.StaticMap`: the static obstacles of the scene (never
    the people). ``clearance_resolution`` [m]: cell of the clearance raster."""

    def __init__(self, static_map, clearance_resolution: float = 0.1):
        self.static_map = static_map
        grid, occupied = occupancy_grid(static_map.scene, clearance_resolution, 0.0)
        occupied = np.pad(occupied, 1, constant_values=True)  # a ring of wall cells around the bounds
        res = clearance_resolution
        self.resolution = float(res)
        """Cell [m] of the clearance raster (its lookups are within about a cell of the exact value)."""
        self._clear_grid = Grid((grid.origin[0] - res, grid.origin[1] - res), res, occupied.shape)
        self._clear = signed_clearance(occupied, res)
        self._goal: np.ndarray | None = None
        self._source = None  # raster of source_distance, built on first use (False: no sources)
        self._field: _GridField | None = None

    @classmethod
    def from_env(cls, env) -> "MapKnowledge":
        """The map of a :class:`~testbed.env.CrowdNavEnv` (or a wrapper around one)."""
        return cls(env.unwrapped.static_map)

    def field(self, goal: np.ndarray) -> _GridField:
        """The :class:`NavigationField` of ``goal`` ``(2,)`` [m] (cached while the goal stays)."""
        goal = np.asarray(goal, np.float64).reshape(2)
        if self._field is None or not np.allclose(goal, self._goal, atol=1e-4):
            gf = self.static_map.goal_field(goal)
            self._goal, self._field = goal.copy(), _GridField(gf.grid, gf.values, self._clear_grid, self._clear)
        return self._field

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Clearance [m] ``(n,)`` of ``points`` ``(n, 2)`` (see :class:`NavigationField`)."""
        return self._clear_grid.sample(self._clear, points)

    def source_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance [m] ``(n,)`` from ``points`` ``(n, 2)`` to the regions people spawn in (0 inside;
        +inf when no flow spawns anyone), from a raster on the clearance grid built at the first call
        (:meth:`~testbed.env.StaticMap.source_regions`: the scene's entrances, part of its floor plan)."""
        if self._source is None:
            regions = self.static_map.source_regions()
            if regions is None:
                self._source = False
            else:
                shapely.prepare(regions)
                centers = self._clear_grid.cell_centers().reshape(-1, 2)
                self._source = shapely.distance(regions, shapely.points(centers)).reshape(self._clear.shape)
        if self._source is False:
            return np.full(len(np.asarray(points).reshape(-1, 2)), np.inf)
        return self._clear_grid.sample(self._source, points)

    def segment_clearances(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Exact clearance [m] ``(n,)`` along the straight motions ``starts`` -> ``ends`` ``(n, 2)``
        [m] (the env's own collision geometry, :meth:`~testbed.env.StaticMap.segment_clearances`)."""
        return self.static_map.segment_clearances(starts, ends)


class PatchField:
    """The :class:`NavigationField` of one observation's occupancy patch (see the module docstring).

    occupancy ``(C, C)`` (1 = obstacle; row i grows with y, column j with x), centred on ``center``
    ``(2,)`` [m] with cells of ``cell`` [m]; ``robot_radius`` [m] inflates obstacles for the paths.
    """

    def __init__(self, occupancy: np.ndarray, center: np.ndarray, goal: np.ndarray, cell: float,
                 robot_radius: float):
        occ = np.asarray(occupancy) > 0.5
        if occ.ndim != 2 or occ.shape[0] != occ.shape[1]:
            raise ValueError(f"PatchField: occupancy must be a square (C, C) patch, got shape {occ.shape}")
        C = occ.shape[0]
        center = np.asarray(center, np.float64).reshape(2)
        self.goal = np.asarray(goal, np.float64).reshape(2)
        origin = center - C * cell / 2.0  # lower-left corner of cell (0, 0)
        self.grid = Grid((float(origin[0]), float(origin[1])), float(cell), (C, C))
        self._clear = signed_clearance(occ, cell)
        self._lo, self._hi = origin, origin + C * cell
        self._values = self._local_distance(self._clear > robot_radius)

    def _local_distance(self, free: np.ndarray) -> np.ndarray:
        C = free.shape[0]
        centers = self.grid.cell_centers().reshape(-1, 2)
        straight = np.linalg.norm(centers - self.goal, axis=1)
        idx = np.arange(C * C).reshape(C, C)
        rows, cols, w = [], [], []
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            x0, x1 = max(0, -dx), C - max(0, dx)  # cells (y, x) with (y + dy, x + dx) inside; dy >= 0
            a, b = idx[:C - dy, x0:x1], idx[dy:, x0 + dx:x1 + dx]
            ok = free.ravel()[a.ravel()] & free.ravel()[b.ravel()]
            rows.append(a.ravel()[ok]), cols.append(b.ravel()[ok])
            w.append(np.full(int(ok.sum()), self.grid.resolution * np.hypot(dx, dy)))
        n = C * C
        border = np.zeros((C, C), bool)
        border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
        inside = np.all((self.goal >= self._lo) & (self.goal < self._hi))
        if inside:  # the free cells within 2 cells of the goal, at their straight distance
            src = np.flatnonzero(free.ravel() & (straight <= 2.0 * self.grid.resolution))
            if len(src) == 0:
                gi = self.grid.to_index(self.goal[None])[0]
                src = np.array([idx[gi[0], gi[1]]])
            src_w = straight[src]
        else:
            src = idx[border & free]
            src_w = straight[src]
        r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        # a virtual node n joined to each source cell by its start value
        r = np.concatenate([r, np.full(len(src), n)])
        c = np.concatenate([c, src])
        ww = np.concatenate([ww, src_w + 1e-9])
        graph = sp.csr_matrix((ww, (r, c)), shape=(n + 1, n + 1))
        dist = dijkstra(graph, directed=False, indices=n)[:n]
        # cells not reached (blocked or obstacle): straight distance plus a detour allowance
        dist = np.where(np.isfinite(dist), dist, straight + 2.0 * C * self.grid.resolution)
        return dist.reshape(C, C)

    def goal_distance(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, np.float64).reshape(-1, 2)
        inside = np.all((p >= self._lo) & (p < self._hi), axis=1)
        out = np.linalg.norm(p - self.goal, axis=1)
        if inside.any():
            out[inside] = self.grid.sample(self._values, p[inside])
        return out

    def clearance(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, np.float64).reshape(-1, 2)
        inside = np.all((p >= self._lo) & (p < self._hi), axis=1)
        out = np.full(len(p), 1e3)
        if inside.any():
            out[inside] = self.grid.sample(self._clear, p[inside])
        return out
