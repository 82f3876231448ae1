"""ExamplePool: the completed windows of one scene that in-context predictors draw examples from.

- Causal: only completed windows enter (past and future observed); each entry records the step at
  which it entered (``now`` when given, else the window's last future step). ``visible(t)`` lists the
  entries a query at step ``t`` may use: those that entered at or before ``t``; since a window may
  not enter before its future has ended, a visible window's future never ends after ``t``.
- Bounded: at most ``capacity`` entries. Eviction ``"coverage"`` (default) keeps spatial coverage:
  when full, the entry removed is the oldest one in the most crowded cell of a ``cell`` [m] grid over
  the primaries' last observed positions (ties: the cell holding the oldest entry). Rare places keep
  their examples while busy places recycle theirs. ``"fifo"`` removes the oldest entry.
- Vectorised: entries live in preallocated arrays that grow by doubling up to ``capacity``
  (amortised O(1) append); evicted slots are refilled in place, so ``[0, size)`` is always dense.
- Feature cache: a predictor may store per-entry features under a model key; changing the key clears
  the cache, and an evicted or replaced slot loses its features.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed import T_OBS, T_PRED
from testbed.data.windows import N_MAX, WindowSet
from testbed.predict.examples import mask_neighbour_futures

__all__ = ["ExamplePool", "ExampleArrays", "EVICTIONS"]

EVICTIONS = ("coverage", "fifo")


@dataclass
class ExampleArrays:
    """Examples gathered for a model, for index arrays of any shape ``S`` (e.g. (Q, M)).

    ex_traj: ``S + (N, T, 2)`` float32 [m], each example centred on its own primary's last observed
        position; 0 where masked or invalid.
    ex_mask: ``S + (N, T)`` bool; neighbours' future steps are always False (an example is the
        agents' pasts plus its primary's future, as TrajICL defines it).
    origin: ``S + (2,)`` float64 [m] the primary's last observed world position.
    valid: ``S`` bool, False where the index was -1.
    """

    ex_traj: np.ndarray
    ex_mask: np.ndarray
    origin: np.ndarray
    valid: np.ndarray


class ExamplePool:
    """Bounded, causal pool of completed windows (one scene). See the module docstring."""

    def __init__(self, capacity: int = 20_000, eviction: str = "coverage", cell: float = 2.0,
                 n_agents: int = N_MAX, t_obs: int = T_OBS, t_pred: int = T_PRED):
        if capacity < 1:
            raise ValueError(f"ExamplePool: capacity={capacity} must be >= 1")
        if eviction not in EVICTIONS:
            raise ValueError(f"ExamplePool: eviction={eviction!r}, expected one of {EVICTIONS}")
        if cell <= 0:
            raise ValueError(f"ExamplePool: cell={cell} [m] must be > 0")
        self.capacity, self.eviction, self.cell = int(capacity), eviction, float(cell)
        self.n_agents, self.t_obs, self.t_pred = int(n_agents), int(t_obs), int(t_pred)
        self.version = 0
        """Incremented on every change of the entries (for caches such as an STES index)."""
        self._alloc(0)
        self._cache_key = None
        self._cache: np.ndarray | None = None
        self._cache_ok = np.zeros(0, bool)
        self._serial = 0
        self._index = None
        self._index_version = -1

    # -- storage -----------------------------------------------------------------------------
    def _alloc(self, n: int) -> None:
        T = self.t_obs + self.t_pred
        self.size = 0
        self._traj = np.zeros((n, self.n_agents, T, 2), np.float32)
        self._mask = np.zeros((n, self.n_agents, T), bool)
        self._pid = np.zeros(n, np.int64)
        self._t0 = np.zeros(n, np.int64)
        self._entered = np.zeros(n, np.int64)
        self._order = np.zeros(n, np.int64)  # insertion serial: age tie-break
        self._cellid = np.zeros(n, np.int64)
        self._count: dict[int, int] = {}  # entries per grid cell
        self._filled = 0  # slots [0, _filled) hold entries

    def _grow(self, need: int) -> None:
        have = len(self._pid)
        if need <= have:
            return
        new = min(self.capacity, max(need, 2 * have, 64))
        for name in ("_traj", "_mask", "_pid", "_t0", "_entered", "_order", "_cellid"):
            old = getattr(self, name)
            arr = np.zeros((new,) + old.shape[1:], old.dtype)
            arr[: self.size] = old[: self.size]
            setattr(self, name, arr)
        if self._cache is not None:
            arr = np.zeros((new,) + self._cache.shape[1:], self._cache.dtype)
            arr[: self.size] = self._cache[: self.size]
            self._cache = arr
        ok = np.zeros(new, bool)
        ok[: len(self._cache_ok)] = self._cache_ok[: new]
        self._cache_ok = ok

    def _cell_of(self, xy: np.ndarray) -> np.ndarray:
        g = np.floor(np.asarray(xy, np.float64) / self.cell).astype(np.int64)
        return (g[..., 0] + (1 << 20)) * (1 << 21) + (g[..., 1] + (1 << 20))

    # -- adding --------------------------------------------------------------------------------
    def add(self, windows: WindowSet, now: int | None = None) -> int:
        """Add completed windows; returns the number added.

        ``now``: the current step (same clock as the windows' ``t0``). Windows whose future ends after
        ``now`` are rejected with ValueError (they are not complete yet). Without ``now`` (offline),
        each window is taken to enter at its own last step.
        """
        if windows.t_obs != self.t_obs or windows.t_pred != self.t_pred:
            raise ValueError(f"ExamplePool.add: windows have t_obs={windows.t_obs}, t_pred={windows.t_pred}; "
                             f"pool has {self.t_obs}, {self.t_pred}")
        W = len(windows)
        if W == 0:
            return 0
        end = windows.end_step
        if now is not None and (end > now).any():
            i = int(np.argmax(end > now))
            raise ValueError(f"ExamplePool.add: window of pedestrian {windows.primary_id[i]} ends at step "
                             f"{end[i]}, after now={now}; only completed windows may enter")
        windows = windows.with_agents(self.n_agents)
        entered = end if now is None else np.full(W, now, np.int64)
        cells = self._cell_of(windows.origin)
        n_free = min(W, self.capacity - self.size)
        self._grow(self.size + n_free)
        slots = np.empty(W, np.int64)
        slots[:n_free] = np.arange(self.size, self.size + n_free)
        self.size += n_free
        self._write(slots[:n_free], windows, np.arange(n_free), entered, cells)
        for j in range(n_free, W):  # pool full: one eviction per further window
            slots[j] = self._victim(int(cells[j]))
            self._write(slots[j : j + 1], windows, np.arange(j, j + 1), entered, cells)
        self.version += 1
        return W

    def _write(self, slots, windows, rows, entered, cells) -> None:
        """Write window ``rows`` into ``slots``; a slot's previous entry (if any) is forgotten."""
        for c in self._cellid[slots[slots < self._filled]]:
            self._count[int(c)] -= 1
        self._filled = max(self._filled, int(slots.max()) + 1 if len(slots) else 0)
        for c in cells[rows]:
            self._count[int(c)] = self._count.get(int(c), 0) + 1
        self._traj[slots] = windows.traj[rows]
        self._mask[slots] = windows.mask[rows]
        self._pid[slots] = windows.primary_id[rows]
        self._t0[slots] = windows.t0[rows]
        self._entered[slots] = entered[rows]
        self._order[slots] = self._serial + np.arange(len(rows))
        self._serial += len(rows)
        self._cellid[slots] = cells[rows]
        self._cache_ok[slots] = False

    def _victim(self, incoming_cell: int) -> int:
        """Slot to overwrite when full, counting the incoming window in its cell."""
        n = self.size
        age = self._order[:n]
        if self.eviction == "fifo":
            return int(np.argmin(age))
        counts = {c: k + (c == incoming_cell) for c, k in self._count.items() if k > 0}
        top = max(counts.values())
        best_slot, best_age = -1, None
        for c in (c for c, k in counts.items() if k == top):  # ties: the cell holding the oldest entry
            members = np.nonzero(self._cellid[:n] == c)[0]
            if len(members) == 0:
                continue  # only the incoming window is in this cell
            j = members[np.argmin(age[members])]
            if best_age is None or age[j] < best_age:
                best_slot, best_age = int(j), age[j]
        if best_slot < 0:  # every crowded cell holds only the incoming window: fall back to oldest
            best_slot = int(np.argmin(age))
        return best_slot

    def reset(self) -> None:
        """Remove every entry and cached feature."""
        self._alloc(0)
        self._cache, self._cache_ok, self._cache_key = None, np.zeros(0, bool), None
        self.version += 1

    # -- views for selection -------------------------------------------------------------------
    def __len__(self) -> int:
        return self.size

    @property
    def past(self) -> np.ndarray:
        """``(size, t_obs, 2)`` float32 world [m], primaries' observed pasts."""
        return self._traj[: self.size, 0, : self.t_obs]

    @property
    def future(self) -> np.ndarray:
        """``(size, t_pred, 2)`` float32 world [m], primaries' futures."""
        return self._traj[: self.size, 0, self.t_obs :]

    @property
    def origin(self) -> np.ndarray:
        """``(size, 2)`` primaries' last observed world positions [m]."""
        return self._traj[: self.size, 0, self.t_obs - 1].astype(np.float64)

    @property
    def entered(self) -> np.ndarray:
        """``(size,)`` step at which each entry entered."""
        return self._entered[: self.size]

    @property
    def end_step(self) -> np.ndarray:
        """``(size,)`` last future step of each entry's window."""
        return self._t0[: self.size] + self.t_obs + self.t_pred - 1

    @property
    def primary_id(self) -> np.ndarray:
        return self._pid[: self.size]

    def visible(self, t: int) -> np.ndarray:
        """``(n,)`` indices of the entries a query at step ``t`` may use (entered at or before ``t``)."""
        return np.nonzero(self._entered[: self.size] <= t)[0]

    def windows(self) -> WindowSet:
        """The entries as a WindowSet (copies)."""
        n = self.size
        return WindowSet(self._traj[:n].copy(), self._mask[:n].copy(), self._pid[:n].copy(),
                         self._t0[:n].copy(), np.zeros(n, np.int64), ["pool"], self.t_obs)

    def stes_index(self):
        """An :class:`~testbed.predict.stes_index.STESIndex` over the current entries (rebuilt on change).

        A tree pays off only when the same entries are queried again. So (with numba) the entries
        of a pool that changed since it was last queried get a tree-less index first (every query
        scans every row; nothing to build: a pool that changes at every step, as online in the
        closed loop, never builds a tree), and a tree once they are queried a second time."""
        from testbed.predict.stes_index import STESIndex, compiled_available

        if self._index is not None and self._index_version == self.version:
            return self.build_stes_index()  # queried again unchanged: the tree (built once)
        self._index = STESIndex(self.past, tree=not compiled_available())
        self._index_version = self.version
        return self._index

    def build_stes_index(self):
        """The tree :class:`~testbed.predict.stes_index.STESIndex` over the current entries, built now
        (for a pool that will be queried many times unchanged; :meth:`stes_index` then returns it)."""
        from testbed.predict.stes_index import STESIndex

        if (self._index is None or self._index_version != self.version
                or (not self._index.tree and self.size >= STESIndex.DENSE_BELOW)):
            self._index = STESIndex(self.past)
            self._index_version = self.version
        return self._index

    def gather(self, indices: np.ndarray) -> ExampleArrays:
        """Example arrays for pool ``indices`` of any shape S (-1 = empty slot); see ExampleArrays."""
        idx = np.asarray(indices, dtype=np.int64)
        valid = idx >= 0
        if valid.any() and idx.max() >= self.size:
            raise ValueError(f"ExamplePool.gather: index {idx.max()} outside pool of size {self.size}")
        safe = np.where(valid, idx, 0)
        if self.size == 0:
            T = self.t_obs + self.t_pred
            return ExampleArrays(np.zeros(idx.shape + (self.n_agents, T, 2), np.float32),
                                 np.zeros(idx.shape + (self.n_agents, T), bool),
                                 np.zeros(idx.shape + (2,)), valid)
        traj = self._traj[safe]
        mask = mask_neighbour_futures(self._mask[safe] & valid[..., None, None], self.t_obs)
        origin = traj[..., 0, self.t_obs - 1, :].astype(np.float64)
        centred = np.where(mask[..., None], traj - origin[..., None, None, :], 0.0).astype(np.float32)
        return ExampleArrays(centred, mask, np.where(valid[..., None], origin, 0.0), valid)

    # -- feature cache ------------------------------------------------------------------------
    def cached_features(self, key, indices: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """Cached features under ``key`` for ``indices`` -> (features ``S + F`` or None, have ``S`` bool).

        A different ``key`` than the one stored means nothing is cached (the old cache is dropped).
        """
        idx = np.asarray(indices, dtype=np.int64)
        if key != self._cache_key or self._cache is None:
            if key != self._cache_key:
                self._cache, self._cache_key = None, key
                self._cache_ok[:] = False
            return None, np.zeros(idx.shape, bool)
        ok = (idx >= 0) & (idx < self.size)
        safe = np.where(ok, idx, 0)
        have = ok & self._cache_ok[safe]
        return self._cache[safe], have

    def store_features(self, key, indices: np.ndarray, features: np.ndarray) -> None:
        """Store ``features`` ``(n, *F)`` for entries ``indices`` ``(n,)`` under ``key``."""
        idx = np.asarray(indices, dtype=np.int64).ravel()
        features = np.asarray(features)
        if features.shape[:1] != idx.shape:
            raise ValueError(f"ExamplePool.store_features: {len(idx)} indices but features {features.shape}")
        if len(idx) and (idx.min() < 0 or idx.max() >= self.size):
            raise ValueError(f"ExamplePool.store_features: index outside pool of size {self.size}")
        if key != self._cache_key or self._cache is None or self._cache.shape[1:] != features.shape[1:]:
            self._cache_key = key
            self._cache = np.zeros((len(self._pid),) + features.shape[1:], features.dtype)
            self._cache_ok[:] = False
        self._cache[idx] = features
        self._cache_ok[idx] = True

    def memory_bytes(self) -> int:
        """Bytes held by the pool's arrays and its feature cache (allocated, not just used)."""
        arrays = (self._traj, self._mask, self._pid, self._t0, self._entered, self._order, self._cellid,
                  self._cache_ok)
        total = sum(a.nbytes for a in arrays)
        return total + (self._cache.nbytes if self._cache is not None else 0)
