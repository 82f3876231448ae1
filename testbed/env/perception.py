"""What the robot perceives of the crowd: detections per step, and the tracks built from them.

Per observation step, :class:`Perception` turns the true crowd (ids, positions, radii) into
detections, in this order:

1. range: a person is a candidate when the distance between the robot's centre and theirs is at
   most ``sensor_range`` [m];
2. occlusion (``occlusion=True``): the segment between the two centres must not cross an obstacle
   (shapely, exact on the scene outlines). Other people never occlude;
3. dropped detections: each remaining detection is lost independently with ``drop_probability``;
4. tracking noise: each kept position gets i.i.d. Gaussian noise of std ``noise_std`` [m] per axis
   (combined in quadrature with the scene's ``domain.sensor_noise``).

Identities are perfect (no id switches): a detection carries the person's true id.

:class:`TrackHistory` is the rolling buffer of the last ``length`` steps of detections; it builds the
observed pasts ``(N_max, T, 2)`` of the ``N_max`` tracks nearest to the robot (see
:meth:`TrackHistory.nearest`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import shapely

from testbed.scene import Scene

__all__ = ["PerceptionConfig", "PeopleFrame", "Perception", "TrackHistory"]


@dataclass(frozen=True)
class PerceptionConfig:
    """Perception knobs for stress tests.

    sensor_range: people farther than this from the robot's centre are not detected [m] (inf: all).
    occlusion: people whose centre is hidden behind an obstacle (line of sight crosses it) are not detected.
    noise_std: std of Gaussian position noise per axis on each detection [m] (0: exact).
    drop_probability: chance that a detection is lost in a step, independently per person and step.
    """

    sensor_range: float = 10.0
    occlusion: bool = True
    noise_std: float = 0.0
    drop_probability: float = 0.0

    def __post_init__(self) -> None:
        if not self.sensor_range > 0:
            raise ValueError(f"PerceptionConfig.sensor_range must be > 0 [m], got {self.sensor_range}")
        if not self.noise_std >= 0:
            raise ValueError(f"PerceptionConfig.noise_std must be >= 0 [m], got {self.noise_std}")
        if not 0.0 <= self.drop_probability < 1.0:
            raise ValueError(f"PerceptionConfig.drop_probability must lie in [0, 1), got {self.drop_probability}")


@dataclass(frozen=True, eq=False)
class PeopleFrame:
    """People at one step: ids ``(M,)`` int64 sorted ascending, positions ``(M, 2)`` [m], radii
    ``(M,)`` [m]. Used for detections (positions as measured) and for the true crowd."""

    ids: np.ndarray
    positions: np.ndarray
    radii: np.ndarray

    def __eq__(self, other) -> bool:
        return isinstance(other, PeopleFrame) and all(
            np.array_equal(getattr(self, k), getattr(other, k)) for k in ("ids", "positions", "radii"))

    __hash__ = None

    def __len__(self) -> int:
        return len(self.ids)

    @staticmethod
    def empty() -> "PeopleFrame":
        return PeopleFrame(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0))

    @staticmethod
    def of(ids, positions, radii) -> "PeopleFrame":
        """Sorted by id (copies)."""
        ids = np.asarray(ids, dtype=np.int64)
        order = np.argsort(ids, kind="stable")
        return PeopleFrame(ids[order], np.asarray(positions, dtype=float).reshape(-1, 2)[order],
                           np.asarray(radii, dtype=float)[order])


class Perception:
    """PeopleFrame of the crowd from the robot's position in ``scene`` (see the module docstring)."""

    def __init__(self, scene: Scene, config: PerceptionConfig | None = None):
        self.config = config or PerceptionConfig()
        self.noise_std = float(np.hypot(self.config.noise_std, scene.domain.sensor_noise))
        union = scene.obstacle_union()
        self._occluders = None if union.is_empty else union
        if self._occluders is not None:
            shapely.prepare(self._occluders)

    def visible(self, robot: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """Which of ``positions`` ``(n, 2)`` [m] are within range and in line of sight of ``robot``
        ``(2,)`` [m], ``(n,)`` bool (no randomness)."""
        positions = np.asarray(positions, dtype=float).reshape(-1, 2)
        robot = np.asarray(robot, dtype=float).reshape(2)
        d = np.linalg.norm(positions - robot, axis=1)
        ok = d <= self.config.sensor_range
        if self.config.occlusion and self._occluders is not None and ok.any():
            idx = np.flatnonzero(ok)
            seg = np.stack([np.broadcast_to(robot, (len(idx), 2)), positions[idx]], axis=1)  # (n, 2, 2)
            hidden = shapely.intersects(self._occluders, shapely.linestrings(seg))
            ok[idx[hidden]] = False
        return ok

    def detect(self, robot: np.ndarray, ids: np.ndarray, positions: np.ndarray, radii: np.ndarray,
               rng: np.random.Generator) -> PeopleFrame:
        """PeopleFrame of the people ``ids`` ``(n,)`` at true ``positions`` ``(n, 2)`` [m] with
        ``radii`` ``(n,)`` [m], seen from ``robot`` ``(2,)`` [m]. Draws from ``rng`` (always the same
        number of draws for a given n, so streams stay aligned whatever is detected)."""
        ids = np.asarray(ids, dtype=np.int64)
        positions = np.asarray(positions, dtype=float).reshape(-1, 2)
        radii = np.asarray(radii, dtype=float)
        keep = self.visible(robot, positions)
        u = rng.random(len(ids))
        noise = rng.standard_normal((len(ids), 2))
        if self.config.drop_probability > 0:
            keep &= u >= self.config.drop_probability
        measured = positions + self.noise_std * noise if self.noise_std > 0 else positions.copy()
        order = np.argsort(ids[keep], kind="stable")
        return PeopleFrame(ids[keep][order], measured[keep][order], radii[keep][order])


class TrackHistory:
    """Rolling buffer of the last ``length`` steps of :class:`PeopleFrame` (oldest first)."""

    def __init__(self, length: int):
        if length < 1:
            raise ValueError(f"TrackHistory: length must be >= 1, got {length}")
        self.length = int(length)
        self._frames: deque[PeopleFrame] = deque(maxlen=self.length)

    def __len__(self) -> int:
        return len(self._frames)

    def clear(self) -> None:
        self._frames.clear()

    def push(self, detections: PeopleFrame) -> None:
        """Append one step (the oldest step falls out once ``length`` steps are held)."""
        self._frames.append(detections)

    def frames(self) -> list[PeopleFrame]:
        return list(self._frames)

    def stacked(self, steps: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The last ``steps`` (default ``length``) steps as arrays over every id seen in them.

        Returns (ids ``(P,)`` int64 ascending, positions ``(steps, P, 2)`` [m] (0 where unseen),
        mask ``(steps, P)`` bool, radii ``(P,)`` [m] from each id's latest detection). Steps before
        the buffer's first are all-masked (the buffer is left-padded).
        """
        steps = self.length if steps is None else int(steps)
        frames = list(self._frames)[-steps:] if steps > 0 else []
        pad = steps - len(frames)
        ids = np.unique(np.concatenate([f.ids for f in frames])) if frames else np.zeros(0, np.int64)
        P = len(ids)
        positions = np.zeros((steps, P, 2))
        mask = np.zeros((steps, P), bool)
        radii = np.zeros(P)
        for k, f in enumerate(frames):
            col = np.searchsorted(ids, f.ids)
            positions[pad + k, col] = f.positions
            mask[pad + k, col] = True
            radii[col] = f.radii
        return ids, positions, mask, radii

    def nearest(self, robot: np.ndarray, n_max: int, t_obs: int):
        """Observed pasts of the ``n_max`` tracks nearest to ``robot`` ``(2,)`` [m].

        A track is eligible when it was detected at least once in the last ``t_obs`` steps; its
        distance is from ``robot`` to its latest detected position. Slots are filled nearest first
        (ties: lower id); unused slots are zeros with an all-False mask and id -1.
        Returns (past ``(n_max, t_obs, 2)`` [m], mask ``(n_max, t_obs)`` bool, radii ``(n_max,)`` [m],
        ids ``(n_max,)`` int64, latest ``(n_max, 2)`` [m] latest detected position).
        """
        ids, pos, mask, radii = self.stacked(t_obs)
        past = np.zeros((n_max, t_obs, 2))
        out_mask = np.zeros((n_max, t_obs), bool)
        out_radii = np.zeros(n_max)
        out_ids = np.full(n_max, -1, np.int64)
        latest_pos = np.zeros((n_max, 2))
        if len(ids) == 0:
            return past, out_mask, out_radii, out_ids, latest_pos
        last = t_obs - 1 - np.argmax(mask[::-1], axis=0)  # (P,) latest detected step
        latest = pos[last, np.arange(len(ids))]
        dist = np.linalg.norm(latest - np.asarray(robot, dtype=float), axis=1)
        order = np.lexsort((ids, dist))[:n_max]
        n = len(order)
        past[:n] = pos[:, order].transpose(1, 0, 2)
        out_mask[:n] = mask[:, order].T
        out_radii[:n] = radii[order]
        out_ids[:n] = ids[order]
        latest_pos[:n] = latest[order]
        return past, out_mask, out_radii, out_ids, latest_pos
