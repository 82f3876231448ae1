"""Geometry and colours for the 3D viewer: extruded obstacles, a unit cylinder, circles, palettes.

Plain numpy and shapely, no viser: the viewer hands these arrays to viser. World frame, z up, [m].
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

__all__ = [
    "triangulate",
    "extrude",
    "floor_patch",
    "merge_meshes",
    "unit_cylinder",
    "circle_segments",
    "polyline_segments",
    "flow_colors",
    "speed_colors",
    "rank_colors",
    "fade",
]

FLOW_PALETTE = np.array([
    [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
    [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207],
], dtype=np.uint8)
"""Colours of flows 0..9 (matplotlib's tab10), repeated beyond."""

NO_FLOW = np.array([90, 90, 90], dtype=np.uint8)


def _polygons(geom: BaseGeometry) -> list[shapely.Polygon]:
    if isinstance(geom, shapely.Polygon):
        return [] if geom.is_empty else [geom]
    if hasattr(geom, "geoms"):
        return [p for g in geom.geoms for p in _polygons(g)]
    return []


def triangulate(geom: BaseGeometry) -> np.ndarray:
    """Triangles covering a (multi)polygon, holes respected: ``(F, 3, 2)`` [m]."""
    tris = []
    for poly in _polygons(geom):
        for tri in shapely.constrained_delaunay_triangles(poly).geoms:
            tris.append(np.asarray(tri.exterior.coords)[:3])
    return np.asarray(tris, dtype=float).reshape(-1, 3, 2)


def extrude(geom: BaseGeometry, height: float, base: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A prism over a (multi)polygon from z=``base`` to ``base + height`` [m]: top cap and side walls
    (no bottom; it stands on the floor). Returns vertices ``(V, 3)`` float32, faces ``(F, 3)`` uint32;
    every face has its own vertices so flat shading shows the edges."""
    top = triangulate(geom)
    caps = np.concatenate([top, np.full((*top.shape[:2], 1), base + height)], axis=-1).reshape(-1, 3)
    sides = []
    for poly in _polygons(geom):
        for ring in [poly.exterior, *poly.interiors]:
            xy = np.asarray(ring.coords)  # closed: first == last
            a, b = xy[:-1], xy[1:]
            lo_a, lo_b = np.c_[a, np.full(len(a), base)], np.c_[b, np.full(len(b), base)]
            hi_a, hi_b = lo_a + [0, 0, height], lo_b + [0, 0, height]
            sides.append(np.stack([lo_a, lo_b, hi_b, lo_a, hi_b, hi_a], axis=1).reshape(-1, 3))
    vertices = np.concatenate([caps, *sides]) if sides else caps
    faces = np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3)
    return vertices.astype(np.float32), faces


def floor_patch(geom: BaseGeometry, z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A flat (multi)polygon at height ``z`` [m]: vertices ``(V, 3)`` float32, faces ``(F, 3)`` uint32."""
    tris = triangulate(geom)
    vertices = np.concatenate([tris, np.full((*tris.shape[:2], 1), z)], axis=-1).reshape(-1, 3)
    return vertices.astype(np.float32), np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3)


def merge_meshes(meshes) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate ``[(vertices (V, 3), faces (F, 3)), ...]`` into one mesh."""
    verts, faces, start = [], [], 0
    for v, f in meshes:
        verts.append(np.asarray(v, np.float32))
        faces.append(np.asarray(f, np.uint32) + start)
        start += len(v)
    if not verts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    return np.concatenate(verts), np.concatenate(faces)


def unit_cylinder(segments: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder of radius 1 from z=0 to z=1 with a top cap: vertices ``(V, 3)``, faces ``(F, 3)``.
    Scaled per instance by (radius, radius, height)."""
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.c_[np.cos(a), np.sin(a)]
    bottom = np.c_[ring, np.zeros(segments)]
    top = np.c_[ring, np.ones(segments)]
    vertices = np.concatenate([bottom, top, [[0.0, 0.0, 1.0]]]).astype(np.float32)
    i = np.arange(segments)
    j = (i + 1) % segments
    sides = np.concatenate([np.c_[i, j, segments + j], np.c_[i, segments + j, segments + i]])
    cap = np.c_[np.full(segments, 2 * segments), segments + i, segments + j]
    return vertices, np.concatenate([sides, cap]).astype(np.uint32)


def circle_segments(center, radius: float, z: float = 0.02, segments: int = 48) -> np.ndarray:
    """A circle as line segments ``(segments, 2, 3)`` [m]."""
    a = np.linspace(0, 2 * np.pi, segments + 1)
    pts = np.c_[center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), np.full(segments + 1, z)]
    return np.stack([pts[:-1], pts[1:]], axis=1)


def polyline_segments(points: np.ndarray, z: float = 0.02) -> np.ndarray:
    """Consecutive points ``(L, 2)`` (or ``(L, 3)``) as segments ``(L-1, 2, 3)``."""
    points = np.asarray(points, dtype=float)
    if points.shape[-1] == 2:
        points = np.c_[points, np.full(len(points), z)]
    return np.stack([points[:-1], points[1:]], axis=1)


def flow_colors(flow: np.ndarray) -> np.ndarray:
    """RGB ``(N, 3)`` uint8 per flow index ``(N,)`` (-1: grey)."""
    flow = np.asarray(flow, dtype=np.int64)
    out = FLOW_PALETTE[np.mod(flow, len(FLOW_PALETTE))]
    out[flow < 0] = NO_FLOW
    return out


_SPEED_STOPS = np.array([0.0, 0.5, 1.0, 1.5, 2.0])  # [m/s]
_SPEED_RGB = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float)


def speed_colors(speed: np.ndarray) -> np.ndarray:
    """RGB ``(N, 3)`` uint8 for speeds ``(N,)`` [m/s] on a viridis-like ramp from 0 to 2 m/s."""
    speed = np.asarray(speed, dtype=float)
    return np.stack([np.interp(speed, _SPEED_STOPS, _SPEED_RGB[:, c]) for c in range(3)], -1).astype(np.uint8)


def rank_colors(rank: np.ndarray, count: int) -> np.ndarray:
    """RGB ``(E, 3)`` uint8 for similarity ranks (0 = most similar: red; least similar: blue)."""
    t = np.clip(np.asarray(rank, float) / max(count - 1, 1), 0, 1)[:, None]
    return ((1 - t) * np.array([220, 30, 30]) + t * np.array([40, 90, 220])).astype(np.uint8)


def fade(colors: np.ndarray, amount: np.ndarray, to=(245, 245, 245)) -> np.ndarray:
    """Blend ``colors`` ``(..., 3)`` towards ``to`` by ``amount`` in [0, 1] (broadcast)."""
    amount = np.clip(np.asarray(amount, float), 0, 1)[..., None]
    return ((1 - amount) * colors + amount * np.asarray(to, float)).astype(np.uint8)
