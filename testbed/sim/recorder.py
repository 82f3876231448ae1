"""Recording the crowd at the observation rate into :class:`~testbed.data.tracks.Tracks`."""

from __future__ import annotations

import numpy as np

from testbed import OBS_DT
from testbed.data.tracks import PER_STEP, PER_TRACK, Tracks

__all__ = ["TrackRecorder"]

_ATTRIBUTES = (("flow", np.int64), ("radius", np.float64), ("preferred_speed", np.float64), ("group", np.int64))
"""Per-track attributes, as stored in ``Tracks.meta`` (value at first sight), and their dtypes."""


class TrackRecorder:
    """Collects one frame per observation step: ids ``(n,)`` and positions ``(n, 2)`` [m].

    Per-track attributes (flow index, radius, preferred speed, group) are kept as seen on a
    track's first frame; the robot's position is stored per frame when there is a robot (NaN
    before it exists). In the :class:`Tracks`, ``meta[PER_TRACK]`` lists the per-track entries
    and ``meta[PER_STEP]`` the per-step one (``robot_positions`` ``(T, 2)``).
    """

    def __init__(self, dt: float = OBS_DT, flow_names: list[str] | None = None, scene_name: str = ""):
        self.dt = dt
        self.flow_names = list(flow_names or [])
        self.scene_name = scene_name
        self._frames_ids: list[np.ndarray] = []
        self._frames_pos: list[np.ndarray] = []
        self._frames_attrs: list[tuple[np.ndarray, ...]] = []
        self._robot: list[np.ndarray] = []
        self._has_robot = False

    @property
    def num_frames(self) -> int:
        return len(self._frames_ids)

    def record(self, ids: np.ndarray, positions: np.ndarray, flow: np.ndarray, radius: np.ndarray,
               speed: np.ndarray, group: np.ndarray, robot_position: np.ndarray | None = None) -> None:
        """Store one frame. All per-person arrays are ``(n,)`` except ``positions`` ``(n, 2)`` [m]."""
        self._frames_ids.append(np.array(ids, np.int64))
        self._frames_pos.append(np.array(positions, float).reshape(-1, 2))
        self._frames_attrs.append(tuple(np.array(v, dtype) for v, (_, dtype)
                                        in zip((flow, radius, speed, group), _ATTRIBUTES)))
        if robot_position is not None:
            self._has_robot = True
            self._robot.append(np.asarray(robot_position, float).reshape(2).copy())
        else:
            self._robot.append(np.full(2, np.nan))

    def tracks(self) -> Tracks:
        """The recording so far; columns sorted by id (= order of first appearance)."""
        T = len(self._frames_ids)
        ids_all = np.concatenate(self._frames_ids) if T else np.zeros(0, np.int64)
        all_ids, first = np.unique(ids_all, return_index=True)  # first sighting of each id
        P = len(all_ids)
        positions = np.zeros((T, P, 2))
        mask = np.zeros((T, P), bool)
        for t, (ids, pos) in enumerate(zip(self._frames_ids, self._frames_pos)):
            cols = np.searchsorted(all_ids, ids)
            positions[t, cols] = pos
            mask[t, cols] = True
        meta: dict = {}
        for a, (name, dtype) in enumerate(_ATTRIBUTES):
            values = np.concatenate([f[a] for f in self._frames_attrs]) if T else np.zeros(0, dtype)
            meta[name] = values[first]
        meta[PER_TRACK] = [name for name, _ in _ATTRIBUTES]
        meta["flow_names"] = list(self.flow_names)
        meta["scene"] = self.scene_name
        if self._has_robot:
            meta["robot_positions"] = np.array(self._robot).reshape(T, 2)
            meta[PER_STEP] = ["robot_positions"]
        return Tracks(positions, mask, all_ids, self.dt, 0, meta)
