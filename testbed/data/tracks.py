"""Tracks: positions of many pedestrians over time at the observation rate."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from testbed import OBS_DT

__all__ = ["Tracks", "PER_TRACK", "PER_STEP"]

PER_TRACK = "per_track"
"""Meta key listing the names of the meta entries that hold one value per track, ``(P, ...)``."""
PER_STEP = "per_step"
"""Meta key listing the names of the meta entries that hold one value per step, ``(T, ...)``."""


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
        ``meta[PER_TRACK]`` (a list of names) says which entries are per-track arrays ``(P, ...)``
        and ``meta[PER_STEP]`` which are per-step arrays ``(T, ...)``; :meth:`select` and
        :meth:`from_step` slice exactly those. Without a ``PER_TRACK`` list (data written before
        it existed), arrays whose first axis has length P count as per-track, which is ambiguous
        when T == P: producers should always write the lists.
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
        for list_key, length, what in ((PER_TRACK, P, "tracks"), (PER_STEP, T, "steps")):
            for k in self.meta.get(list_key, ()):
                v = self.meta.get(k)
                if not isinstance(v, np.ndarray) or v.shape[:1] != (length,):
                    shape = getattr(v, "shape", type(v).__name__)
                    raise ValueError(f"Tracks: meta[{k!r}] is listed in meta[{list_key!r}] but has shape "
                                     f"{shape}, expected ({length}, ...) for {length} {what}")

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

    def per_track_keys(self) -> list[str]:
        """Names of the meta entries with one value per track (see the class docstring)."""
        if PER_TRACK in self.meta:
            return list(self.meta[PER_TRACK])
        per_step = set(self.meta.get(PER_STEP, ()))
        return [k for k, v in self.meta.items()
                if k not in per_step and isinstance(v, np.ndarray) and v.shape[:1] == (self.num_tracks,)]

    def per_step_keys(self) -> list[str]:
        """Names of the meta entries with one value per step (listed in ``meta[PER_STEP]``)."""
        return list(self.meta.get(PER_STEP, ()))

    def select(self, columns: np.ndarray) -> "Tracks":
        """A new Tracks with only the given track columns (indices or a bool mask over P);
        per-track metadata follows, everything else is kept as it is."""
        columns = np.asarray(columns)
        per_track = set(self.per_track_keys())
        meta = {k: (v[columns] if k in per_track else v) for k, v in self.meta.items()}
        return Tracks(self.positions[:, columns], self.mask[:, columns], self.ids[columns],
                      self.dt, self.frame0, meta)

    def from_step(self, step: int, frames_per_step: int = 10) -> "Tracks":
        """A new Tracks of steps ``step..T-1`` (all tracks kept, even empty ones); per-step metadata
        follows and ``frame0`` advances by ``frames_per_step`` per step."""
        if not 0 <= step <= self.num_steps:
            raise ValueError(f"Tracks.from_step: step {step} outside [0, {self.num_steps}]")
        per_step = set(self.per_step_keys())
        meta = {k: (v[step:] if k in per_step else v) for k, v in self.meta.items()}
        return Tracks(self.positions[step:], self.mask[step:], self.ids, self.dt,
                      self.frame0 + frames_per_step * step, meta)
