"""Motion statistics against hand-computed values on tiny tracks."""

import numpy as np

from testbed.data import Tracks
from testbed.experiments.motion_stats import motion_statistics


def test_walkers_and_a_stander():
    T = 6
    pos = np.zeros((T, 3, 2))
    pos[:, 0, 0] = np.arange(T) * 0.4          # 1.0 m/s straight
    pos[:, 1, 0] = 10 + np.arange(T) * 0.2     # 0.5 m/s straight
    pos[:, 2] = [10.5, 1.0]                   # standing next to walker 1 at first
    mask = np.ones((T, 3), dtype=bool)
    mask[4:, 2] = False
    s = motion_statistics(Tracks(pos, mask, ids=[1, 2, 3]))
    # 5 steps for the walkers, 3 for the stander (steps 0-1, 1-2, 2-3 observed on both ends)
    speeds = np.r_[np.full(5, 1.0), np.full(5, 0.5), np.zeros(3)]
    assert np.isclose(s.speed_mean, speeds.mean())
    assert np.isclose(s.standing_share, np.mean([1 / 3] * 3 + [0, 0]))
    assert s.turning_mean_deg < 1e-9
    assert s.tracks == 3 and s.steps == T


def test_turning_counts_heading_change():
    ang = np.radians(np.arange(8) * 30.0)
    pos = np.cumsum(np.stack([np.cos(ang), np.sin(ang)], -1) * 0.5, axis=0)[:, None, :]
    s = motion_statistics(Tracks(pos, np.ones((8, 1), bool), ids=[0]))
    assert np.isclose(s.turning_mean_deg, 30.0)
