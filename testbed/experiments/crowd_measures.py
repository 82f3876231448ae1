"""Measurements of a crowd's motion used by the calibration: density and speed in an area (the
fundamental diagram, held against Weidmann's curve), line-crossing flows, and the lane order
parameter. Functions of recorded :class:`~testbed.data.tracks.Tracks` only."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from testbed.data.tracks import Tracks

__all__ = ["WEIDMANN_FREE_SPEED", "WEIDMANN_GAMMA", "WEIDMANN_JAM_DENSITY", "FD_TOLERANCE", "SPECIFIC_FLOW_RANGE",
           "weidmann_speed", "MeasurementArea", "area_density_speed", "FDBin", "bin_fundamental_diagram",
           "line_crossing_times", "steady_flow", "lane_order", "lane_order_series"]


WEIDMANN_FREE_SPEED = 1.34
"""Free walking speed of Weidmann's curve [m/s]."""
WEIDMANN_GAMMA = 1.913
"""Shape constant of Weidmann's curve [ped/m^2]."""
WEIDMANN_JAM_DENSITY = 5.4
"""Density where Weidmann's curve reaches zero speed [ped/m^2]."""
FD_TOLERANCE = 0.2
"""Largest relative speed error of a density bin that still passes."""
SPECIFIC_FLOW_RANGE = (1.2, 2.2)
"""Accepted specific flow through a 1 m door [ped/(m s)]."""


def weidmann_speed(density) -> np.ndarray:
    """Weidmann's speed [m/s] at ``density`` [ped/m^2] (array or scalar); 0 at and above 5.4."""
    rho = np.asarray(density, dtype=float)
    with np.errstate(divide="ignore"):
        v = WEIDMANN_FREE_SPEED * (1.0 - np.exp(-WEIDMANN_GAMMA * (1.0 / rho - 1.0 / WEIDMANN_JAM_DENSITY)))
    return np.clip(v, 0.0, None)





@dataclass(frozen=True)
class MeasurementArea:
    """Axis-aligned measurement rectangle [m]."""

    xmin: float
    xmax: float
    ymin: float
    ymax: float

    def __post_init__(self) -> None:
        if not (self.xmax > self.xmin and self.ymax > self.ymin):
            raise ValueError(f"MeasurementArea: empty rectangle x [{self.xmin}, {self.xmax}] y [{self.ymin}, {self.ymax}]")

    @property
    def area(self) -> float:
        """[m^2]"""
        return (self.xmax - self.xmin) * (self.ymax - self.ymin)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """``points`` ``(..., 2)`` [m] -> ``(...)`` bool (edges inclusive at min, exclusive at max)."""
        x, y = points[..., 0], points[..., 1]
        return (x >= self.xmin) & (x < self.xmax) & (y >= self.ymin) & (y < self.ymax)


def area_density_speed(tracks: Tracks, area: MeasurementArea) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Classical density and mean speed in ``area`` per step.

    For step t (0..T-2), the people inside ``area`` at t who are also observed at t+1 count:
    density = their number / area [ped/m^2]; speed = the mean of |x(t+1) - x(t)| / dt [m/s] over
    them (NaN when nobody is inside). Returns ``(density, speed, count)``, each ``(T-1,)``.
    """
    valid = tracks.mask[:-1] & tracks.mask[1:]
    inside = valid & area.contains(tracks.positions[:-1])
    count = inside.sum(axis=1)
    step_speed = np.linalg.norm(np.diff(tracks.positions, axis=0), axis=-1) / tracks.dt
    total = np.where(inside, step_speed, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return count / area.area, speed, count


@dataclass(frozen=True)
class FDBin:
    """One density bin of the fundamental diagram.

    lo, hi: bin edges [ped/m^2]; samples: number of steps in the bin; density: their mean density;
    speed: mean of their mean speeds [m/s]; reference: Weidmann's speed at ``density``;
    rel_error: (speed - reference) / reference; passed: |rel_error| <= ``FD_TOLERANCE`` (False
    when the bin has fewer than the minimum number of samples).
    """

    lo: float
    hi: float
    samples: int
    density: float
    speed: float
    reference: float
    rel_error: float
    passed: bool


def bin_fundamental_diagram(density: np.ndarray, speed: np.ndarray, edges, min_samples: int = 10,
                            tolerance: float = FD_TOLERANCE) -> list[FDBin]:
    """Bin step samples ``density`` ``(S,)`` [ped/m^2] / ``speed`` ``(S,)`` [m/s] by density.

    ``edges`` ``(B+1,)`` increasing [ped/m^2]; a sample falls in [lo, hi). NaN speeds are dropped.
    """
    density = np.asarray(density, float).ravel()
    speed = np.asarray(speed, float).ravel()
    if density.shape != speed.shape:
        raise ValueError(f"bin_fundamental_diagram: density {density.shape} and speed {speed.shape} differ")
    edges = np.asarray(edges, float)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"bin_fundamental_diagram: edges must increase, got {edges.tolist()}")
    ok = np.isfinite(speed)
    density, speed = density[ok], speed[ok]
    bins = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (density >= lo) & (density < hi)
        n = int(sel.sum())
        if n == 0:
            bins.append(FDBin(float(lo), float(hi), 0, math.nan, math.nan, math.nan, math.nan, False))
            continue
        rho, v = float(density[sel].mean()), float(speed[sel].mean())
        ref = float(weidmann_speed(rho))
        err = (v - ref) / ref
        bins.append(FDBin(float(lo), float(hi), n, rho, v, ref, err, n >= min_samples and abs(err) <= tolerance))
    return bins


def line_crossing_times(tracks: Tracks, x_line: float, y_range: tuple[float, float] | None = None) -> np.ndarray:
    """Times [s] at which tracks first cross the vertical line ``x = x_line`` in +x direction.

    A crossing is a pair of consecutive observed steps with x(t) < x_line <= x(t+1) (and, when
    ``y_range`` is given, the interpolated crossing point's y inside it); its time is interpolated
    linearly, counted from frame 0 of ``tracks``. One time per crossing track, sorted, ``(K,)``.
    """
    pos = tracks.positions
    valid = tracks.mask[:-1] & tracks.mask[1:]
    x0, x1 = pos[:-1, :, 0], pos[1:, :, 0]
    cross = valid & (x0 < x_line) & (x1 >= x_line)
    frac = np.where(cross, (x_line - x0) / np.where(cross, x1 - x0, 1.0), 0.0)
    if y_range is not None:
        y = pos[:-1, :, 1] + frac * (pos[1:, :, 1] - pos[:-1, :, 1])
        cross &= (y >= y_range[0]) & (y <= y_range[1])
    has = cross.any(axis=0)
    first = cross.argmax(axis=0)[has]
    cols = np.flatnonzero(has)
    return np.sort((first + frac[first, cols]) * tracks.dt)


def steady_flow(times: np.ndarray, start: float, end: float) -> float:
    """Crossings per second [ped/s] among ``times`` [s] in the window [start, end)."""
    if not end > start:
        raise ValueError(f"steady_flow: window [{start}, {end}) is empty")
    times = np.asarray(times, float)
    return float(((times >= start) & (times < end)).sum() / (end - start))


def lane_order(positions: np.ndarray, direction: np.ndarray, band: float = 0.4, ahead: float = 8.0,
               axis=(1.0, 0.0)) -> float:
    """Lane order parameter of one frame.

    positions ``(N, 2)`` [m]; direction ``(N,)`` +1 / -1, each person's walking sense along ``axis``
    (unit vector of the corridor). For person i, the neighbours are the others j with lateral offset
    |(x_j - x_i) . axis_perp| <= ``band`` [m] and 0 < direction_i (x_j - x_i) . axis <= ``ahead`` [m];
    phi_i = ((n_same - n_opp) / (n_same + n_opp))^2. Returns the mean of phi_i over the people with at
    least one neighbour (NaN when nobody has one). 1: everybody sees only their own kind in their
    lane ahead; random mixing of two equal streams gives about 1/n for n neighbours.
    """
    x = np.asarray(positions, float).reshape(-1, 2)
    d = np.asarray(direction, float).reshape(-1)
    if len(d) != len(x):
        raise ValueError(f"lane_order: {len(x)} positions but {len(d)} directions")
    if not np.all(np.abs(d) == 1):
        raise ValueError("lane_order: directions must be +1 or -1")
    ax = np.asarray(axis, float)
    ax = ax / np.linalg.norm(ax)
    perp = np.array([-ax[1], ax[0]])
    rel = x[None, :, :] - x[:, None, :]  # (N, N, 2): j relative to i
    along = (rel @ ax) * d[:, None]
    lateral = np.abs(rel @ perp)
    nb = (along > 0) & (along <= ahead) & (lateral <= band)
    same = d[:, None] == d[None, :]
    n_same = (nb & same).sum(axis=1)
    n_opp = (nb & ~same).sum(axis=1)
    n = n_same + n_opp
    has = n > 0
    if not has.any():
        return math.nan
    return float((((n_same - n_opp)[has] / n[has]) ** 2).mean())


def lane_order_series(tracks: Tracks, direction: np.ndarray, rng: np.random.Generator, shuffles: int = 5,
                      band: float = 0.4, ahead: float = 8.0, axis=(1.0, 0.0), region=None,
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Lane order per step of ``tracks`` and its random-mixing reference.

    direction ``(P,)`` +1 / -1 per track; region: optional :class:`MeasurementArea` restricting who
    counts. The reference is the mean over ``shuffles`` random permutations of the directions among
    the people present in the step. Returns ``(phi, phi_shuffled)``, each ``(T,)`` (NaN where undefined).
    """
    direction = np.asarray(direction)
    T = tracks.num_steps
    phi = np.full(T, np.nan)
    phi_mix = np.full(T, np.nan)
    for t in range(T):
        present = tracks.mask[t].copy()
        if region is not None:
            present &= region.contains(tracks.positions[t])
        if present.sum() < 2:
            continue
        pts, dirs = tracks.positions[t, present], direction[present]
        phi[t] = lane_order(pts, dirs, band, ahead, axis)
        vals = [lane_order(pts, rng.permutation(dirs), band, ahead, axis) for _ in range(shuffles)]
        vals = [v for v in vals if not math.isnan(v)]
        phi_mix[t] = float(np.mean(vals)) if vals else math.nan
    return phi, phi_mix
