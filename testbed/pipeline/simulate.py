"""Prediction windows from simulated scenes: the predictor's training and evaluation data."""

from __future__ import annotations

from testbed import T_OBS, T_PRED
from testbed.data.tracks import Tracks
from testbed.data.windows import WindowSet, extract_windows
from testbed.scene import Scene

__all__ = ["simulate_tracks", "simulate_windows"]


def simulate_tracks(scene: Scene, *, duration_s: float, seed: int, warmup_s: float = 0.0) -> Tracks:
    """Run the simulator on ``scene`` and return the tracks after ``warmup_s`` [s].

    The warm-up lets a scene that starts empty fill up before recording counts.
    """
    from testbed.sim import Simulator  # the sim is only needed when data is generated

    sim = Simulator(scene, seed=seed)
    tracks = sim.run(warmup_s + duration_s)
    skip = int(round(warmup_s / tracks.dt))
    after = tracks.from_step(skip)
    return after.select(after.mask.any(axis=0))


def simulate_windows(scene: Scene, *, duration_s: float, seed: int, warmup_s: float = 10.0,
                     stride: int = 2, n_max: int = 16, t_obs: int = T_OBS, t_pred: int = T_PRED) -> WindowSet:
    """Windows ``(W, n_max, t_obs + t_pred, 2)`` of one simulated run of ``scene`` (named after it)."""
    tracks = simulate_tracks(scene, duration_s=duration_s, seed=seed, warmup_s=warmup_s)
    return extract_windows(tracks, t_obs=t_obs, t_pred=t_pred, n_max=n_max, stride=stride, scene=scene.name)
