"""Synthetic scenes for the TrajICL tests: pedestrians on straight lines or constant-rate curves.

Each scene has its own motion rule, so a model that reads the scene's examples can do better
than one that cannot. Everything derives from the seed.
"""

from __future__ import annotations

import numpy as np

from testbed.data.tracks import Tracks
from testbed.data.windows import WindowSet, extract_windows


def synthetic_tracks(seed: int, *, turn_rate: float, steps: int = 60, n_peds: int = 24,
                     speed: float = 0.5) -> Tracks:
    """Pedestrians entering at staggered steps; heading turns by ``turn_rate`` [rad/step].

    speed is in [m/step]; each track lasts 25-40 steps.
    """
    rng = np.random.default_rng(seed)
    pos = np.zeros((steps, n_peds, 2))
    mask = np.zeros((steps, n_peds), bool)
    for p in range(n_peds):
        start = int(rng.integers(0, steps - 25))
        length = int(rng.integers(25, 41))
        heading = rng.uniform(0, 2 * np.pi)
        xy = rng.uniform(-6, 6, 2)
        v = speed * rng.uniform(0.8, 1.2)
        for t in range(start, min(steps, start + length)):
            pos[t, p] = xy
            mask[t, p] = True
            xy = xy + v * np.array([np.cos(heading), np.sin(heading)])
            heading += turn_rate
    return Tracks(pos, mask, np.arange(n_peds))


def synthetic_windows(seed: int = 0, n_scenes: int = 2, **kwargs) -> list[WindowSet]:
    """One WindowSet per scene; scene i turns at +-0.12 rad/step or goes straight."""
    rates = [0.0, 0.12, -0.12]
    return [extract_windows(synthetic_tracks(seed + 100 * i, turn_rate=rates[i % 3], **kwargs), stride=2,
                            n_max=6, scene=f"synthetic{i}") for i in range(n_scenes)]


def random_batch(B=3, M=4, N=5, seed=0):
    """A random TrajICLBatch of B queries, M examples, N agents (agent 0 observed, one padded)."""
    import torch

    from testbed.predict.trajicl import TrajICLBatch

    g = torch.Generator().manual_seed(seed)
    query_mask = torch.rand(B, N, 9, generator=g) > 0.3
    query_mask[:, 0] = True
    query_mask[:, -1] = False  # one fully padded agent
    ex_mask = torch.rand(B, M, N, 21, generator=g) > 0.3
    ex_mask[:, :, 0] = True
    q = torch.randn(B, N, 9, 2, generator=g) * query_mask[..., None]
    e = torch.randn(B, M, N, 21, 2, generator=g) * ex_mask[..., None]
    return TrajICLBatch(q, query_mask, e, ex_mask, torch.randn(B, M, 2, generator=g),
                        torch.ones(B, M, dtype=torch.bool), torch.randn(B, 12, 2, generator=g))
