"""Tracks: positions of many pedestrians over time at the observation rate."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from testbed import OBS_DT

__all__ = ["Tracks"]


@dataclass
class Tracks:
    """Recorded trajectories on a regular time grid.

    positions: ``(T, P, 2)`` float64 [m], world frame; entries where ``mask`` is False are 0.
    mask: ``(T, P)`` bool, True where pedestrian p was present at step t.
    ids: ``(P,)`` int64, stable pedestrian ids (unique).
    dt: step [s] (0.4 s for ETH-UCY-like data).
    frame0: frame id of step 0 in the ETH-UCY convention (10 frames per 0.4 s step).
    meta: free-form per-track or per-file metadata that survives npz round trips
        (e.g. ``{"flow": (P,) int array}``); values must be numpy arrays or JSON-able.
    """

    positions: np.ndarray
    mask: np.ndarray
    ids: np.ndarray
    dt: float = OBS_DT
    frame0: int = 0
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.mask = np.asarray(self.mask, dtype=bool)
        self.ids = np.asarray(self.ids, dtype=np.int64)
        T, P = self.mask.shape
        if self.positions.shape != (T, P, 2):
            raise ValueError(f"Tracks: positions has shape {self.positions.shape}, expected {(T, P, 2)}")
        if self.ids.shape != (P,):
            raise ValueError(f"Tracks: ids has shape {self.ids.shape}, expected {(P,)}")
        if len(np.unique(self.ids)) != P:
            raise ValueError("Tracks: ids are not unique")
        if not np.isfinite(self.positions[self.mask]).all():
            raise ValueError("Tracks: non-finite positions where mask is True")
        self.positions = np.where(self.mask[..., None], self.positions, 0.0)

    @property
    def num_steps(self) -> int:
        return self.mask.shape[0]

    @property
    def num_tracks(self) -> int:
        return self.mask.shape[1]

    def first_appearance(self) -> np.ndarray:
        """Step index at which each track first appears, ``(P,)`` int (T for empty tracks)."""
        present = self.mask.any(axis=0)
        first = self.mask.argmax(axis=0)
        return np.where(present, first, self.num_steps)

    def select(self, columns: np.ndarray) -> "Tracks":
        """A new Tracks with only the given track columns (indices or a bool mask over P)."""
        columns = np.asarray(columns)
        meta = {
            k: (v[columns] if isinstance(v, np.ndarray) and v.shape[:1] == (self.num_tracks,) else v)
            for k, v in self.meta.items()
        }
        return Tracks(self.positions[:, columns], self.mask[:, columns], self.ids[columns],
                      self.dt, self.frame0, meta)
