"""Episode recordings: what happened in one episode, step by step, in a file anyone can open safely.

A recording is one ``.npz`` file (numpy's zip of arrays, read with ``allow_pickle=False``) with a JSON
header stored as a ``uint8`` array under the key ``header``. Format ``testbed-episode``, version 1:

header (JSON object)
    format "testbed-episode"; version 1; scene: the scene as its TOML-shaped dict
    (:func:`testbed.scene.scene_to_dict`); dt: step [s]; num_steps; layers: the optional
    layers present (names below); metrics: names of the per-step metrics; robot: null or
    {radius [m], goal [x, y] [m] or null, goal_radius [m] or null, sensor_range [m] or null};
    example_past_steps: how many of an example's points are its observed past (the rest is its
    future); outcome: null or a string ("success", "collision", "timeout", ...); info: free JSON
    (seed, agent, predictor, command line).

arrays (S steps; every ragged table has rows sorted by step and ``*_offsets`` ``(S+1,)`` int64 so that
step ``s`` owns rows ``offsets[s]:offsets[s+1]``)
    time ``(S,)`` float64 [s]
    ped_offsets ``(S+1,)``; ped_ids ``(R,)`` int64; ped_positions ``(R, 2)`` float64 [m];
    ped_velocities ``(R, 2)`` float64 [m/s]; ped_radii ``(R,)`` float64 [m]; ped_flow ``(R,)`` int32
    (index into the scene's flows, -1 none); ped_standing ``(R,)`` bool
    layer "goals": ped_goals ``(R, 2)`` float64 [m], where each person heads now
    layer "robot": robot_position ``(S, 2)``, robot_velocity ``(S, 2)`` float64 [m], [m/s]
    layer "plan": plan_offsets ``(S+1,)``; plan_points ``(Q, 2)`` float64 [m], the robot's planned path
    layer "predictions": pred_offsets ``(S+1,)``; pred_ids ``(P,)`` int64; pred_modes
    ``(P, K, T_pred, 2)`` float32 [m] absolute future positions
    layer "examples": ex_offsets ``(S+1,)``; ex_query ``(E,)`` int64 id of the pedestrian whose
    prediction used the example; ex_trajectories ``(E, L, 2)`` float32 [m] the pool window (past then
    future, absolute coordinates); ex_rank ``(E,)`` int32, 0 = most similar; ex_similarity ``(E,)``
    float32 (NaN when the selector gives no score)
    metric/NAME ``(S,)`` float64, NaN where undefined at that step

Write with :class:`EpisodeWriter` (``add_step`` per step, then ``save``); read with
:func:`testbed.data.recording_reader.read_recording`, which rejects foreign, corrupt or unknown-version files with a
:class:`RecordingError` naming the file and the reason. :meth:`EpisodeRecording.frame` gives the
:class:`Frame` of one step, the unit that the viewer draws (a live loop builds Frames directly).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from testbed import OBS_DT, T_OBS
from testbed.errors import UserError

__all__ = [
    "FORMAT",
    "VERSION",
    "LAYERS",
    "RecordingError",
    "RobotSpec",
    "Predictions",
    "InContextExamples",
    "Frame",
    "EpisodeWriter",
]

FORMAT = "testbed-episode"
VERSION = 1
LAYERS = ("goals", "robot", "plan", "predictions", "examples")
"""Optional layers, in the order the header lists them."""


class RecordingError(UserError, ValueError):
    """A recording cannot be read or written. ``str(err)`` reads ``FILE: REASON``."""

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


@dataclass(frozen=True)
class RobotSpec:
    """What stays fixed about the robot over an episode: radius [m], goal ``(2,)`` [m], goal radius [m],
    sensor range [m] (None where unknown or unlimited)."""

    radius: float
    goal: tuple[float, float] | None = None
    goal_radius: float | None = None
    sensor_range: float | None = None

    def to_dict(self) -> dict:
        return {"radius": self.radius, "goal": None if self.goal is None else list(self.goal),
                "goal_radius": self.goal_radius, "sensor_range": self.sensor_range}


@dataclass(frozen=True)
class Predictions:
    """One step's predicted futures: ids ``(P,)`` int64; modes ``(P, K, T_pred, 2)`` [m] absolute."""

    ids: np.ndarray
    modes: np.ndarray

    def __post_init__(self):
        ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        modes = np.asarray(self.modes, dtype=np.float32)
        if modes.ndim != 4 or modes.shape[0] != len(ids) or modes.shape[-1] != 2:
            raise ValueError(f"Predictions: modes must be (P={len(ids)}, K, T_pred, 2), got {modes.shape}")
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "modes", modes)


@dataclass(frozen=True)
class InContextExamples:
    """One step's selected in-context examples, one row per (query pedestrian, example).

    query ``(E,)`` int64 pedestrian ids; trajectories ``(E, L, 2)`` [m] pool windows (past then future,
    absolute); rank ``(E,)`` int, 0 = most similar; similarity ``(E,)`` float (NaN when unscored).
    """

    query: np.ndarray
    trajectories: np.ndarray
    rank: np.ndarray
    similarity: np.ndarray | None = None

    def __post_init__(self):
        query = np.asarray(self.query, dtype=np.int64).reshape(-1)
        traj = np.asarray(self.trajectories, dtype=np.float32)
        rank = np.asarray(self.rank, dtype=np.int32).reshape(-1)
        sim = (np.full(len(query), np.nan, np.float32) if self.similarity is None
               else np.asarray(self.similarity, dtype=np.float32).reshape(-1))
        if traj.ndim != 3 or traj.shape[0] != len(query) or traj.shape[-1] != 2:
            raise ValueError(f"InContextExamples: trajectories must be (E={len(query)}, L, 2), got {traj.shape}")
        if len(rank) != len(query) or len(sim) != len(query):
            raise ValueError(f"InContextExamples: rank {rank.shape} and similarity {sim.shape} must be "
                             f"({len(query)},) like query")
        object.__setattr__(self, "query", query)
        object.__setattr__(self, "trajectories", traj)
        object.__setattr__(self, "rank", rank)
        object.__setattr__(self, "similarity", sim)

    def of(self, ped_id: int) -> "InContextExamples":
        """The examples used for pedestrian ``ped_id``, most similar first."""
        sel = np.flatnonzero(self.query == ped_id)
        sel = sel[np.argsort(self.rank[sel], kind="stable")]
        return InContextExamples(self.query[sel], self.trajectories[sel], self.rank[sel], self.similarity[sel])

    def __len__(self) -> int:
        return len(self.query)


@dataclass(frozen=True)
class Frame:
    """Everything drawn at one step; built by :meth:`EpisodeRecording.frame` or by a live loop.

    step; time [s]; ids ``(N,)`` int64; positions ``(N, 2)`` [m]; velocities ``(N, 2)`` [m/s];
    radii ``(N,)`` [m]; flow ``(N,)`` int (-1 none); standing ``(N,)`` bool; goals ``(N, 2)`` [m] or None;
    robot_position, robot_velocity ``(2,)`` or None; plan ``(Q, 2)`` [m] or None; predictions,
    examples or None; metrics: name -> value at this step (NaN where undefined).
    """

    step: int
    time: float
    ids: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    flow: np.ndarray
    standing: np.ndarray
    goals: np.ndarray | None = None
    robot_position: np.ndarray | None = None
    robot_velocity: np.ndarray | None = None
    plan: np.ndarray | None = None
    predictions: Predictions | None = None
    examples: InContextExamples | None = None
    metrics: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def from_state(cls, state, step: int, *, plan=None, predictions: Predictions | None = None,
                   examples: InContextExamples | None = None, metrics: Mapping[str, float] | None = None,
                   ) -> "Frame":
        """A frame from a :class:`~testbed.sim.SimState` (or anything with its attribute names)."""
        n = len(state.ids)
        standing = getattr(state, "standing", None)
        return cls(
            step=int(step), time=float(state.time),
            ids=np.asarray(state.ids, dtype=np.int64).reshape(n),
            positions=np.asarray(state.positions, dtype=float).reshape(n, 2),
            velocities=np.asarray(state.velocities, dtype=float).reshape(n, 2),
            radii=np.asarray(state.radii, dtype=float).reshape(n),
            flow=np.asarray(state.flow, dtype=np.int32).reshape(n),
            standing=np.zeros(n, bool) if standing is None else np.asarray(standing, bool).reshape(n),
            goals=None if getattr(state, "goals", None) is None else np.asarray(state.goals, float).reshape(n, 2),
            robot_position=_vec2_or_none(getattr(state, "robot_position", None)),
            robot_velocity=_vec2_or_none(getattr(state, "robot_velocity", None)),
            plan=None if plan is None else np.asarray(plan, dtype=float).reshape(-1, 2),
            predictions=predictions, examples=examples, metrics=dict(metrics or {}),
        )


def _vec2_or_none(v):
    return None if v is None else np.asarray(v, dtype=float).reshape(2)


class EpisodeWriter:
    """Accumulates an episode step by step, then writes one recording.

    Example::

        writer = EpisodeWriter(scene, robot=RobotSpec(0.3, goal=(9, 0)), info={"seed": 0})
        for step in range(n):
            state = sim.step()
            writer.add_step(state, plan=path, predictions=Predictions(ids, modes), metrics={"min_fde": e})
        writer.save("runs/ep/episode.npz", outcome="success")

    Optional layers are decided by their first step: a layer given at some steps and not others is
    stored as empty at the others (the robot layer must be given at every step once it starts).
    """

    def __init__(self, scene, dt: float = OBS_DT, robot: RobotSpec | None = None, info: Mapping | None = None,
                 example_past_steps: int = T_OBS):
        from testbed.scene import scene_to_dict

        self.scene_dict = scene if isinstance(scene, dict) else scene_to_dict(scene)
        if not dt > 0:
            raise ValueError(f"EpisodeWriter: dt must be > 0 [s], got {dt}")
        self.dt = float(dt)
        self.robot = robot
        self.info = dict(info or {})
        self.example_past_steps = int(example_past_steps)
        self._frames: list[Frame] = []
        json.dumps(self.info)  # fail early on values JSON cannot hold

    @property
    def num_steps(self) -> int:
        return len(self._frames)

    def add_step(self, state, *, plan=None, predictions: Predictions | None = None,
                 examples: InContextExamples | None = None, metrics: Mapping[str, float] | None = None) -> None:
        """Record one step: ``state`` is a :class:`~testbed.sim.SimState` or a :class:`Frame`."""
        if isinstance(state, Frame):
            if any(x is not None for x in (plan, predictions, examples, metrics)):
                raise ValueError("EpisodeWriter.add_step: a Frame already holds its layers; pass them to the Frame")
            frame = state
        else:
            frame = Frame.from_state(state, len(self._frames), plan=plan, predictions=predictions,
                                     examples=examples, metrics=metrics)
        if self._frames and frame.time < self._frames[-1].time:
            raise ValueError(f"EpisodeWriter.add_step: time went back from {self._frames[-1].time} to {frame.time}")
        self._frames.append(frame)

    def arrays(self) -> tuple[dict, dict[str, np.ndarray]]:
        """The header dict and the arrays that :meth:`save` writes."""
        frames = self._frames
        s = len(frames)
        arrays: dict[str, np.ndarray] = {"time": np.array([f.time for f in frames], dtype=np.float64)}
        counts = [len(f.ids) for f in frames]
        arrays["ped_offsets"] = _offsets(counts)
        arrays["ped_ids"] = _cat([f.ids for f in frames], (0,), np.int64)
        arrays["ped_positions"] = _cat([f.positions for f in frames], (0, 2), np.float64)
        arrays["ped_velocities"] = _cat([f.velocities for f in frames], (0, 2), np.float64)
        arrays["ped_radii"] = _cat([f.radii for f in frames], (0,), np.float64)
        arrays["ped_flow"] = _cat([f.flow for f in frames], (0,), np.int32)
        arrays["ped_standing"] = _cat([f.standing for f in frames], (0,), bool)
        layers = []
        if frames and any(f.goals is not None for f in frames):
            layers.append("goals")
            arrays["ped_goals"] = _cat([f.goals if f.goals is not None else np.full((len(f.ids), 2), np.nan)
                                        for f in frames], (0, 2), np.float64)
        with_robot = [f.robot_position is not None for f in frames]
        if any(with_robot):
            if not all(with_robot):
                raise ValueError(f"EpisodeWriter: the robot is missing at step {with_robot.index(False)}")
            layers.append("robot")
            arrays["robot_position"] = np.stack([f.robot_position for f in frames]).astype(np.float64)
            arrays["robot_velocity"] = np.stack([np.zeros(2) if f.robot_velocity is None else f.robot_velocity
                                                 for f in frames]).astype(np.float64)
        if any(f.plan is not None for f in frames):
            layers.append("plan")
            plans = [np.zeros((0, 2)) if f.plan is None else f.plan for f in frames]
            arrays["plan_offsets"] = _offsets([len(p) for p in plans])
            arrays["plan_points"] = _cat(plans, (0, 2), np.float64)
        preds = [f.predictions for f in frames]
        if any(p is not None for p in preds):
            layers.append("predictions")
            shape = next(p.modes.shape[1:] for p in preds if p is not None)
            for k, p in enumerate(preds):
                if p is not None and p.modes.shape[1:] != shape:
                    raise ValueError(f"EpisodeWriter: predictions at step {k} are {p.modes.shape[1:]}, "
                                     f"earlier steps {shape} (K, T_pred, 2)")
            arrays["pred_offsets"] = _offsets([0 if p is None else len(p.ids) for p in preds])
            arrays["pred_ids"] = _cat([p.ids for p in preds if p is not None], (0,), np.int64)
            arrays["pred_modes"] = _cat([p.modes for p in preds if p is not None], (0, *shape), np.float32)
        exs = [f.examples for f in frames]
        if any(e is not None for e in exs):
            layers.append("examples")
            length = next(e.trajectories.shape[1] for e in exs if e is not None)
            for k, e in enumerate(exs):
                if e is not None and e.trajectories.shape[1] != length:
                    raise ValueError(f"EpisodeWriter: examples at step {k} have {e.trajectories.shape[1]} points, "
                                     f"earlier steps {length}")
            present = [e for e in exs if e is not None]
            arrays["ex_offsets"] = _offsets([0 if e is None else len(e) for e in exs])
            arrays["ex_query"] = _cat([e.query for e in present], (0,), np.int64)
            arrays["ex_trajectories"] = _cat([e.trajectories for e in present], (0, length, 2), np.float32)
            arrays["ex_rank"] = _cat([e.rank for e in present], (0,), np.int32)
            arrays["ex_similarity"] = _cat([e.similarity for e in present], (0,), np.float32)
        names = sorted({name for f in frames for name in f.metrics})
        for name in names:
            arrays[f"metric/{name}"] = np.array([float(f.metrics.get(name, np.nan)) for f in frames])
        header = {
            "format": FORMAT, "version": VERSION, "scene": self.scene_dict, "dt": self.dt, "num_steps": s,
            "layers": layers, "metrics": names,
            "robot": None if self.robot is None else self.robot.to_dict(),
            "example_past_steps": self.example_past_steps, "outcome": None, "info": self.info,
        }
        return header, arrays

    def save(self, path, outcome: str | None = None) -> Path:
        """Write the recording to ``path`` (``.npz``, parent folders created); returns the path."""
        path = Path(path)
        header, arrays = self.arrays()
        header["outcome"] = outcome
        try:
            text = json.dumps(header, allow_nan=False)
        except ValueError as err:
            raise RecordingError(path, f"the header cannot be stored as JSON: {err}") from None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "wb") as fh:
                np.savez_compressed(fh, header=np.frombuffer(text.encode("utf-8"), dtype=np.uint8), **arrays)
        except OSError as err:
            raise RecordingError(path, f"cannot write: {err}") from None
        return path


def _offsets(counts) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(np.asarray(counts, dtype=np.int64))]).astype(np.int64)


def _cat(parts, empty_shape, dtype) -> np.ndarray:
    parts = [np.asarray(p, dtype=dtype) for p in parts]
    return np.concatenate(parts).astype(dtype) if parts else np.zeros(empty_shape, dtype)
