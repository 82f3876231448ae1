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
:func:`read_recording`, which rejects foreign, corrupt or unknown-version files with a
:class:`RecordingError` naming the file and the reason. :meth:`EpisodeRecording.frame` gives the
:class:`Frame` of one step, the unit that the viewer draws (a live loop builds Frames directly).
"""

from __future__ import annotations

import json
import math
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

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
    "EpisodeRecording",
    "read_recording",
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


# -- reading ---------------------------------------------------------------------------------------

_LOAD_ERRORS = (OSError, EOFError, ValueError, TypeError, KeyError, zipfile.BadZipFile, zlib.error,
                UnicodeDecodeError, NotImplementedError)


@dataclass(frozen=True)
class EpisodeRecording:
    """A read recording: the header fields and the arrays (see the module docstring for each)."""

    path: str
    header: dict
    arrays: dict[str, np.ndarray]
    scene: Any
    """The :class:`~testbed.scene.Scene` stored in the header (validated on read)."""

    @property
    def version(self) -> int:
        return self.header["version"]

    @property
    def scene_dict(self) -> dict:
        return self.header["scene"]

    @property
    def dt(self) -> float:
        return float(self.header["dt"])

    @property
    def num_steps(self) -> int:
        return len(self.arrays["time"])

    @property
    def times(self) -> np.ndarray:
        """``(S,)`` [s]"""
        return self.arrays["time"]

    @property
    def layers(self) -> tuple[str, ...]:
        return tuple(self.header["layers"])

    @property
    def metric_names(self) -> tuple[str, ...]:
        return tuple(self.header["metrics"])

    @property
    def robot(self) -> RobotSpec | None:
        r = self.header["robot"]
        if r is None:
            return None
        return RobotSpec(r["radius"], None if r.get("goal") is None else tuple(r["goal"]), r.get("goal_radius"),
                         r.get("sensor_range"))

    @property
    def outcome(self) -> str | None:
        return self.header.get("outcome")

    @property
    def info(self) -> dict:
        return self.header.get("info") or {}

    @property
    def example_past_steps(self) -> int:
        return int(self.header.get("example_past_steps", T_OBS))

    def metric(self, name: str) -> np.ndarray:
        """``(S,)`` values of one per-step metric (NaN where undefined)."""
        return self.arrays[f"metric/{name}"]

    def max_pedestrians(self) -> int:
        """Most pedestrians present at once."""
        return int(np.diff(self.arrays["ped_offsets"]).max(initial=0))

    def frame(self, step: int) -> Frame:
        """The :class:`Frame` at ``step`` (0 <= step < num_steps)."""
        if not 0 <= step < self.num_steps:
            raise IndexError(f"{self.path}: step {step} out of range 0..{self.num_steps - 1}")
        a = self.arrays
        lo, hi = a["ped_offsets"][step], a["ped_offsets"][step + 1]
        frame = dict(step=step, time=float(a["time"][step]), ids=a["ped_ids"][lo:hi],
                     positions=a["ped_positions"][lo:hi], velocities=a["ped_velocities"][lo:hi],
                     radii=a["ped_radii"][lo:hi], flow=a["ped_flow"][lo:hi], standing=a["ped_standing"][lo:hi])
        if "goals" in self.layers:
            frame["goals"] = a["ped_goals"][lo:hi]
        if "robot" in self.layers:
            frame["robot_position"] = a["robot_position"][step]
            frame["robot_velocity"] = a["robot_velocity"][step]
        if "plan" in self.layers:
            p0, p1 = a["plan_offsets"][step], a["plan_offsets"][step + 1]
            frame["plan"] = a["plan_points"][p0:p1]
        if "predictions" in self.layers:
            q0, q1 = a["pred_offsets"][step], a["pred_offsets"][step + 1]
            frame["predictions"] = Predictions(a["pred_ids"][q0:q1], a["pred_modes"][q0:q1])
        if "examples" in self.layers:
            e0, e1 = a["ex_offsets"][step], a["ex_offsets"][step + 1]
            frame["examples"] = InContextExamples(a["ex_query"][e0:e1], a["ex_trajectories"][e0:e1],
                                                  a["ex_rank"][e0:e1], a["ex_similarity"][e0:e1])
        frame["metrics"] = {name: float(a[f"metric/{name}"][step]) for name in self.metric_names}
        return Frame(**frame)

    def frames(self):
        """All frames in order."""
        return (self.frame(s) for s in range(self.num_steps))


def read_recording(path) -> EpisodeRecording:
    """Read and validate an episode recording; raises :class:`RecordingError` naming file and reason."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "no such file")
    from testbed.inputs import npz_problem

    if npz_problem(path) and not _is_npy(path):
        raise RecordingError(path, f"not a readable npz file ({npz_problem(path)})")
    try:
        with np.load(path, allow_pickle=False) as data:
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise RecordingError(path, "not a testbed episode recording (a bare .npy array, not an npz)")
            keys = list(data.keys())
            if "header" not in keys:
                raise RecordingError(path, f"not a testbed episode recording (no 'header' array; arrays: "
                                           f"{', '.join(sorted(keys)[:8]) or 'none'})")
            raw = data["header"]
            header = _parse_header(path, raw)
            arrays = {k: data[k] for k in keys if k != "header"}
    except RecordingError:
        raise
    except _LOAD_ERRORS as err:
        raise RecordingError(path, f"not a readable npz file ({type(err).__name__}: {err})") from None
    _validate(path, header, arrays)
    from testbed.scene import SceneError
    from testbed.scene import parse_scene

    try:
        scene = parse_scene(header["scene"], f"{path}:header.scene")
    except SceneError as err:
        raise RecordingError(path, f"header.scene: {err.field}: {err.reason}") from None
    return EpisodeRecording(str(path), header, arrays, scene)


def _is_npy(path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(6) == b"\x93NUMPY"  # a bare .npy: np.load reads it, and the caller names it


def _parse_header(path, raw: np.ndarray) -> dict:
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise RecordingError(path, f"header: expected a 1-d uint8 array of JSON text, got {raw.dtype} {raw.shape}")
    try:
        header = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as err:
        raise RecordingError(path, f"header: not valid JSON ({err})") from None
    if not isinstance(header, dict):
        raise RecordingError(path, f"header: expected a JSON object, got {type(header).__name__}")
    if header.get("format") != FORMAT:
        raise RecordingError(path, f"header.format: expected {FORMAT!r}, got {header.get('format')!r} "
                                   "(not a testbed episode recording)")
    version = header.get("version")
    if version != VERSION:
        raise RecordingError(path, f"header.version: unsupported version {version!r} (this testbed reads "
                                   f"version {VERSION})")
    return header


_HEADER_FIELDS = {"scene": dict, "dt": (int, float), "layers": list, "metrics": list}


def _finite_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _unique_per_step(fail, name: str, ids: np.ndarray, offsets: np.ndarray) -> None:
    """An id appears at most once within each step (the viewer matches steps by id)."""
    step = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    order = np.lexsort((ids, step))
    dup = (step[order][1:] == step[order][:-1]) & (ids[order][1:] == ids[order][:-1])
    if dup.any():
        k = int(np.argmax(dup))
        fail(name, f"id {ids[order][k]} appears twice in step {step[order][k]}")


def _validate(path, header: dict, a: dict[str, np.ndarray]) -> None:
    """Check the header fields and every array's presence, dtype, shape and offsets."""

    def fail(where: str, reason: str):
        raise RecordingError(path, f"{where}: {reason}")

    for key, kind in _HEADER_FIELDS.items():
        if not isinstance(header.get(key), kind) or isinstance(header.get(key), bool):
            fail(f"header.{key}", f"missing or of the wrong type ({type(header.get(key)).__name__})")
    if not header["dt"] > 0:
        fail("header.dt", f"must be > 0 [s], got {header['dt']}")
    unknown = [x for x in header["layers"] if x not in LAYERS]
    if unknown:
        fail("header.layers", f"unknown layer {unknown[0]!r} (known: {', '.join(LAYERS)})")
    if "robot" not in header:
        fail("header.robot", "missing (null when the episode had no robot)")
    robot = header.get("robot")
    if robot is not None and not (isinstance(robot, dict) and _finite_number(robot.get("radius"))
                                  and robot["radius"] > 0):
        fail("header.robot", "expected null or an object with a numeric 'radius' > 0")
    if robot is not None:
        goal = robot.get("goal")
        if goal is not None and not (isinstance(goal, list) and len(goal) == 2 and all(map(_finite_number, goal))):
            fail("header.robot.goal", f"expected null or [x, y], got {str(goal)[:40]}")
        for key in ("goal_radius", "sensor_range"):
            if robot.get(key) is not None and not _finite_number(robot[key]):
                fail(f"header.robot.{key}", f"expected null or a number, got {str(robot[key])[:40]}")
    steps = header.get("example_past_steps", 1)
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= 10_000:
        fail("header.example_past_steps", f"expected an integer in 1..10000, got {str(steps)[:40]}")
    if not all(isinstance(m, str) for m in header["metrics"]):
        fail("header.metrics", "expected a list of names")

    def need(name: str, kinds: str, tail: tuple, rows: int | None = None) -> np.ndarray:
        if name not in a:
            fail(name, "missing array")
        x = a[name]
        if x.dtype.kind not in kinds:
            fail(name, f"wrong dtype {x.dtype}")
        if x.ndim != 1 + len(tail) or any(t is not None and d != t for d, t in zip(x.shape[1:], tail)):
            fail(name, f"wrong shape {x.shape} (expected (rows, {', '.join(str(t) for t in tail)}))"
                 if tail else f"wrong shape {x.shape} (expected (rows,))")
        if rows is not None and len(x) != rows:
            fail(name, f"has {len(x)} rows, expected {rows}")
        if x.dtype.kind == "f" and not np.isfinite(x).all() and not _nan_allowed(name):
            fail(name, "contains NaN or inf")
        return x

    time = need("time", "f", ())
    s = len(time)
    if header.get("num_steps", s) != s:
        fail("header.num_steps", f"says {header.get('num_steps')}, the time array has {s} steps")
    if s > 1 and np.any(np.diff(time) < 0):
        fail("time", "not non-decreasing")

    def offsets(name: str) -> int:
        off = need(name, "iu", (), s + 1)
        if off[0] != 0 or np.any(np.diff(off) < 0):
            fail(name, "offsets must start at 0 and never decrease")
        return int(off[-1])

    r = offsets("ped_offsets")
    _unique_per_step(fail, "ped_ids", need("ped_ids", "iu", (), r), a["ped_offsets"])
    need("ped_positions", "f", (2,), r)
    need("ped_velocities", "f", (2,), r)
    need("ped_radii", "f", (), r)
    need("ped_flow", "iu", (), r)
    need("ped_standing", "b", (), r)
    layers = header["layers"]
    if "goals" in layers:
        need("ped_goals", "f", (2,), r)
    if "robot" in layers:
        if robot is None:
            fail("header.robot", "the robot layer is present but header.robot is null")
        need("robot_position", "f", (2,), s)
        need("robot_velocity", "f", (2,), s)
    if "plan" in layers:
        need("plan_points", "f", (2,), offsets("plan_offsets"))
    if "predictions" in layers:
        p = offsets("pred_offsets")
        _unique_per_step(fail, "pred_ids", need("pred_ids", "iu", (), p), a["pred_offsets"])
        need("pred_modes", "f", (None, None, 2), p)
    if "examples" in layers:
        e = offsets("ex_offsets")
        need("ex_query", "iu", (), e)
        need("ex_trajectories", "f", (None, 2), e)
        need("ex_rank", "iu", (), e)
        need("ex_similarity", "f", (), e)
    for name in header["metrics"]:
        need(f"metric/{name}", "f", (), s)


def _nan_allowed(name: str) -> bool:
    """Arrays where NaN means "not defined here": metrics, unknown goals, unscored examples."""
    return name.startswith("metric/") or name in ("ped_goals", "ex_similarity")
