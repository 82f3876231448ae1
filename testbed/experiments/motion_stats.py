"""Motion statistics of recorded tracks, for holding simulated crowds against real ones.

All statistics use consecutive observed steps of the same track (no interpolation over gaps):
- speed [m/s]: displacement per step / dt;
- standing share: per time step, the fraction of moving-or-not present pedestrians whose speed is
  below ``STANDING_SPEED``, averaged over steps that have anyone present; the still share is the
  same below ``STILL_SPEED`` (standing still, not shuffling);
- turning [deg/step]: absolute heading change between consecutive displacements, counted only where
  both displacements are faster than ``STANDING_SPEED`` (a heading is undefined when standing);
- local density [ped/m^2]: others within ``DENSITY_RADIUS`` of each present pedestrian divided by the
  disc area (no correction at scene borders, the same for sim and real data);
- nearest-neighbour distance [m], where anyone else is present.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

from testbed.data import Tracks

__all__ = ["STANDING_SPEED", "STILL_SPEED", "DENSITY_RADIUS", "MotionStats", "motion_statistics"]

STANDING_SPEED = 0.2
"""Below this speed [m/s] a pedestrian counts as standing."""
STILL_SPEED = 0.1
"""Below this speed [m/s] a pedestrian counts as standing still."""
DENSITY_RADIUS = 2.0
"""Radius [m] of the disc over which local density is counted."""


@dataclass(frozen=True)
class MotionStats:
    """Summary statistics of one set of tracks (see the module docstring for definitions)."""

    tracks: int
    steps: int
    speed_mean: float
    speed_median: float
    speed_p10: float
    speed_p90: float
    standing_share: float
    turning_mean_deg: float
    density_mean: float
    nn_distance_median: float
    mean_present: float
    still_share: float = float("nan")

    def as_dict(self) -> dict:
        return asdict(self)


def step_speeds(tracks: Tracks) -> tuple[np.ndarray, np.ndarray]:
    """Speeds between consecutive observed steps.

    Returns ``(speed, valid)``, both ``(T-1, P)``: speed [m/s] of track p from step t to t+1, and
    whether both steps were observed.
    """
    disp = np.diff(tracks.positions, axis=0)
    valid = tracks.mask[1:] & tracks.mask[:-1]
    speed = np.linalg.norm(disp, axis=-1) / tracks.dt
    return np.where(valid, speed, 0.0), valid


def motion_statistics(tracks: Tracks, speed_samples: np.ndarray | None = None) -> MotionStats:
    """Compute :class:`MotionStats` of ``tracks``. Empty statistics are NaN."""
    speed, valid = step_speeds(tracks)
    speeds = speed[valid]
    nan = float("nan")

    standing = (speed < STANDING_SPEED) & valid
    n_valid = valid.sum(axis=1)
    has = n_valid > 0
    standing_share = float((standing.sum(axis=1)[has] / n_valid[has]).mean()) if has.any() else nan
    still = (speed < STILL_SPEED) & valid
    still_share = float((still.sum(axis=1)[has] / n_valid[has]).mean()) if has.any() else nan

    disp = np.diff(tracks.positions, axis=0)
    moving = valid & (speed > STANDING_SPEED)
    both = moving[1:] & moving[:-1]
    a, b = disp[:-1][both], disp[1:][both]
    turn = np.abs(np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], (a * b).sum(-1)))
    turning = float(np.degrees(turn).mean()) if len(turn) else nan

    densities, nn = [], []
    area = np.pi * DENSITY_RADIUS**2
    for t in range(tracks.num_steps):
        pts = tracks.positions[t, tracks.mask[t]]
        if len(pts) == 0:
            continue
        tree = cKDTree(pts)
        counts = tree.query_ball_point(pts, DENSITY_RADIUS, return_length=True) - 1
        densities.append(counts / area)
        if len(pts) > 1:
            d, _ = tree.query(pts, k=2)
            nn.append(d[:, 1])
    dens = np.concatenate(densities) if densities else np.array([])
    nnd = np.concatenate(nn) if nn else np.array([])

    def q(x, p):
        return float(np.percentile(x, p)) if len(x) else nan

    return MotionStats(
        tracks=int(tracks.mask.any(axis=0).sum()),
        steps=tracks.num_steps,
        speed_mean=float(speeds.mean()) if len(speeds) else nan,
        speed_median=q(speeds, 50),
        speed_p10=q(speeds, 10),
        speed_p90=q(speeds, 90),
        standing_share=standing_share,
        turning_mean_deg=turning,
        density_mean=float(dens.mean()) if len(dens) else nan,
        nn_distance_median=q(nnd, 50),
        mean_present=float(tracks.mask.sum(axis=1)[tracks.mask.any(axis=1)].mean()),
        still_share=still_share,
    )
