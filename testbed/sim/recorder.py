"""Recording the crowd at the observation rate into :class:`~testbed.data.tracks.Tracks`."""

from __future__ import annotations

import numpy as np

from testbed import OBS_DT
from testbed.data.tracks import Tracks

__all__ = ["TrackRecorder"]


class TrackRecorder:
    """Collects one frame per observation step: ids ``(n,)`` and positions ``(n, 2)`` [m].

    Per-track attributes (flow index, radius, preferred speed, group) are stored on first sight;
    the robot's position is stored per frame when there is a robot (NaN before it exists).
    """

    def __init__(self, dt: float = OBS_DT, flow_names: list[str] | None = None, scene_name: str = ""):
        self.dt = dt
        self.flow_names = list(flow_names or [])
        self.scene_name = scene_name
        self._frames_ids: list[np.ndarray] = []
        self._frames_pos: list[np.ndarray] = []
        self._robot: list[np.ndarray] = []
        self._has_robot = False
        self._attrs: dict[str, dict[int, float]] = {"flow": {}, "radius": {}, "preferred_speed": {}, "group": {}}

    @property
    def num_frames(self) -> int:
        return len(self._frames_ids)

    def record(self, ids: np.ndarray, positions: np.ndarray, flow: np.ndarray, radius: np.ndarray,
               speed: np.ndarray, group: np.ndarray, robot_position: np.ndarray | None = None) -> None:
        """Store one frame. All per-person arrays are ``(n,)`` except ``positions`` ``(n, 2)`` [m]."""
        ids = np.asarray(ids, np.int64).copy()
        self._frames_ids.append(ids)
        self._frames_pos.append(np.asarray(positions, float).copy())
        for name, values in (("flow", flow), ("radius", radius), ("preferred_speed", speed), ("group", group)):
            store = self._attrs[name]
            for i, v in zip(ids.tolist(), np.asarray(values).tolist()):
                store.setdefault(i, v)
        if robot_position is not None:
            self._has_robot = True
            self._robot.append(np.asarray(robot_position, float).reshape(2).copy())
        else:
            self._robot.append(np.full(2, np.nan))

    def tracks(self) -> Tracks:
        """The recording so far; columns sorted by id (= order of first appearance)."""
        T = len(self._frames_ids)
        all_ids = np.unique(np.concatenate(self._frames_ids)) if T else np.zeros(0, np.int64)
        P = len(all_ids)
        positions = np.zeros((T, P, 2))
        mask = np.zeros((T, P), bool)
        for t, (ids, pos) in enumerate(zip(self._frames_ids, self._frames_pos)):
            cols = np.searchsorted(all_ids, ids)
            positions[t, cols] = pos
            mask[t, cols] = True
        id_list = all_ids.tolist()
        meta = {
            "flow": np.array([self._attrs["flow"][i] for i in id_list], np.int64),
            "radius": np.array([self._attrs["radius"][i] for i in id_list], float),
            "preferred_speed": np.array([self._attrs["preferred_speed"][i] for i in id_list], float),
            "group": np.array([self._attrs["group"][i] for i in id_list], np.int64),
            "flow_names": list(self.flow_names),
            "scene": self.scene_name,
        }
        if self._has_robot:
            meta["robot_positions"] = np.array(self._robot).reshape(T, 2)
        return Tracks(positions, mask, all_ids, self.dt, 0, meta)
