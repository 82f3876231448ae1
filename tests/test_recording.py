"""Episode recordings: round trips of every layer, the `testbed sim` writer, and rejection of bad files."""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from testbed.cli import main
from testbed.data.recording import (FORMAT, VERSION, EpisodeWriter, Frame, InContextExamples, Predictions,
                                   RecordingError, RobotSpec)
from testbed.data.recording_reader import read_recording
from tests.sim_scenes import door_scene
from tests.viz_episodes import record_episode, yard_scene


def _frames(rng: np.random.Generator, steps: int = 6, k: int = 3, t: int = 4) -> list[Frame]:
    """Random frames with every layer; the number of people changes from step to step."""
    frames = []
    for s in range(steps):
        n = int(rng.integers(0, 5))
        ids = np.sort(rng.choice(50, n, replace=False)).astype(np.int64)
        e = int(rng.integers(0, 4)) if n else 0
        frames.append(Frame(
            step=s, time=0.4 * s, ids=ids, positions=rng.normal(size=(n, 2)), velocities=rng.normal(size=(n, 2)),
            radii=rng.uniform(0.2, 0.3, n), flow=rng.integers(-1, 3, n).astype(np.int32), standing=rng.random(n) < 0.3,
            goals=rng.normal(size=(n, 2)), robot_position=rng.normal(size=2), robot_velocity=rng.normal(size=2),
            plan=rng.normal(size=(int(rng.integers(0, 6)), 2)),
            predictions=Predictions(ids, rng.normal(size=(n, k, t, 2))),
            examples=InContextExamples(rng.choice(ids, e) if n else np.zeros(0, np.int64),
                                       rng.normal(size=(e, 7, 2)), rng.permutation(e),
                                       np.where(rng.random(e) < 0.5, np.nan, rng.random(e))),
            metrics={"clearance_m": float(rng.normal()), "min_fde_m": float("nan") if s < 2 else float(s)},
        ))
    return frames


def _write(frames, path, **kw):
    writer = EpisodeWriter(door_scene(), robot=RobotSpec(0.3, (18.0, 5.0), 0.5, 4.0), info={"seed": 7},
                           example_past_steps=3, **kw)
    for f in frames:
        writer.add_step(f)
    return writer.save(path, outcome="success")


def test_round_trip_every_layer(tmp_path):
    frames = _frames(np.random.default_rng(0))
    rec = read_recording(_write(frames, tmp_path / "ep.npz"))
    assert rec.version == VERSION and rec.outcome == "success" and rec.info == {"seed": 7}
    assert rec.layers == ("goals", "robot", "plan", "predictions", "examples")
    assert rec.robot == RobotSpec(0.3, (18.0, 5.0), 0.5, 4.0)
    assert dataclasses.replace(rec.scene, source=None) == door_scene() and rec.example_past_steps == 3
    assert rec.num_steps == len(frames) and rec.metric_names == ("clearance_m", "min_fde_m")
    for want in frames:
        got = rec.frame(want.step)
        assert got.time == pytest.approx(want.time)
        for name in ("ids", "positions", "velocities", "radii", "flow", "standing", "goals", "robot_position",
                     "robot_velocity", "plan"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
        np.testing.assert_array_equal(got.predictions.ids, want.predictions.ids)
        np.testing.assert_allclose(got.predictions.modes, want.predictions.modes, rtol=1e-6)
        np.testing.assert_array_equal(got.examples.query, want.examples.query)
        np.testing.assert_array_equal(got.examples.rank, want.examples.rank)
        np.testing.assert_allclose(got.examples.trajectories, want.examples.trajectories, rtol=1e-6)
        np.testing.assert_allclose(got.examples.similarity, want.examples.similarity, rtol=1e-6)
        assert got.metrics.keys() == want.metrics.keys()
        for name, value in want.metrics.items():
            assert got.metrics[name] == pytest.approx(value, nan_ok=True)


def test_examples_of_one_pedestrian_come_most_similar_first():
    ex = InContextExamples([3, 5, 3, 3], np.arange(4 * 2 * 2).reshape(4, 2, 2), [2, 0, 0, 1], [0.1, 0.9, 0.8, 0.5])
    mine = ex.of(3)
    assert list(mine.rank) == [0, 1, 2] and list(mine.similarity) == pytest.approx([0.8, 0.5, 0.1])
    assert len(ex.of(99)) == 0


def test_sim_only_recording_has_no_optional_layers_but_goals(tmp_path):
    from testbed.sim import Simulator

    sim = Simulator(door_scene(rate=2.0), seed=1)
    writer = EpisodeWriter(sim.scene)
    states = [sim.step() for _ in range(5)]
    for s in states:
        writer.add_step(s)
    rec = read_recording(writer.save(tmp_path / "ep.npz"))
    assert rec.layers == ("goals",) and rec.robot is None and rec.outcome is None
    for k, s in enumerate(states):
        f = rec.frame(k)
        np.testing.assert_array_equal(f.ids, s.ids)
        np.testing.assert_array_equal(f.positions, s.positions)
        assert f.predictions is None and f.examples is None and f.robot_position is None and f.plan is None


def test_empty_episode_round_trips(tmp_path):
    rec = read_recording(EpisodeWriter(yard_scene()).save(tmp_path / "empty.npz"))
    assert rec.num_steps == 0 and rec.max_pedestrians() == 0
    with pytest.raises(IndexError):
        rec.frame(0)


def test_sim_cli_writes_an_episode_matching_its_tracks(tmp_path, capsys):
    assert main(["sim", "bottleneck_door", "--duration", "2", "--seed", "3", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    assert "episode.npz" in capsys.readouterr().out
    rec = read_recording(tmp_path / "episode.npz")
    tracks = np.load(tmp_path / "tracks.npz")
    assert rec.num_steps == 5 and rec.info["seed"] == 3 and rec.scene.name == "bottleneck_door"
    assert "mean_speed_mps" in rec.metric_names
    positions = tracks["positions"]  # (T, P, 2), rows = recorded steps
    ids = tracks["ids"]
    last = rec.frame(rec.num_steps - 1)
    col = {int(i): c for c, i in enumerate(ids)}
    np.testing.assert_allclose(last.positions, positions[-1, [col[int(i)] for i in last.ids]])
    assert main(["sim", "bottleneck_door", "--duration", "1", "--out", str(tmp_path / "b"), "--no-episode",
                 "--no-progress"]) == 0
    assert not (tmp_path / "b" / "episode.npz").exists()


def test_writer_rejects_inconsistent_layers(tmp_path):
    frames = _frames(np.random.default_rng(1), steps=3)
    bad = Frame(**{**frames[2].__dict__, "predictions": Predictions(frames[2].ids,
                                                                   np.zeros((len(frames[2].ids), 5, 4, 2)))})
    with pytest.raises(ValueError, match="predictions at step 2"):
        _write(frames[:2] + [bad], tmp_path / "a.npz")
    no_robot = Frame(**{**frames[1].__dict__, "robot_position": None})
    with pytest.raises(ValueError, match="robot is missing at step 1"):
        _write([frames[0], no_robot], tmp_path / "b.npz")
    with pytest.raises(ValueError, match="modes must be"):
        Predictions([1, 2], np.zeros((3, 2, 4, 2)))
    with pytest.raises(TypeError):
        EpisodeWriter(yard_scene(), info={"x": object()})
    with pytest.raises(ValueError, match="time went back"):
        w = EpisodeWriter(yard_scene())
        w.add_step(frames[1])
        w.add_step(frames[0])


# -- rejection of bad files ----------------------------------------------------------------------------

def _arrays(path):
    with np.load(path) as data:
        return {k: data[k] for k in data.keys()}


def _rewrite(path, arrays, header=None):
    if header is not None:
        arrays = {**arrays, "header": np.frombuffer(json.dumps(header).encode(), np.uint8)}
    np.savez(path, **arrays)
    return path


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "good.npz"
    return _write(_frames(np.random.default_rng(2)), path)


def _header(arrays):
    return json.loads(arrays["header"].tobytes())


@pytest.mark.parametrize("mutate, reason", [
    (lambda a, h: h.update(version=2), "header.version: unsupported version 2"),
    (lambda a, h: h.update(format="something-else"), "header.format: expected 'testbed-episode'"),
    (lambda a, h: h.update(layers=h["layers"] + ["weather"]), "unknown layer 'weather'"),
    (lambda a, h: h.update(dt=-1), "header.dt: must be > 0"),
    (lambda a, h: h.pop("scene"), "header.scene: missing"),
    (lambda a, h: h["scene"].update(bounds={"xmin": 0}), "header.scene"),
    (lambda a, h: a.pop("ped_positions"), "ped_positions: missing array"),
    (lambda a, h: a.update(ped_radii=a["ped_radii"][:-1]), "ped_radii: has"),
    (lambda a, h: a.update(ped_offsets=a["ped_offsets"][::-1].copy()), "ped_offsets: offsets must start at 0"),
    (lambda a, h: a.update(ped_positions=np.where(np.arange(len(a["ped_positions"]))[:, None] == 0, np.nan,
                                                  a["ped_positions"])), "ped_positions: contains NaN"),
    (lambda a, h: a.update(pred_modes=a["pred_modes"][..., :1]), "pred_modes: wrong shape"),
    (lambda a, h: a.update(ex_rank=a["ex_rank"].astype(float)), "ex_rank: wrong dtype"),
    (lambda a, h: a.update(time=a["time"][::-1].copy()), "time: not non-decreasing"),
    (lambda a, h: a.pop("metric/clearance_m"), "metric/clearance_m: missing array"),
])
def test_reader_names_file_and_reason(good, tmp_path, mutate, reason):
    arrays = _arrays(good)
    header = _header(arrays)
    mutate(arrays, header)
    path = _rewrite(tmp_path / "bad.npz", arrays, header)
    with pytest.raises(RecordingError) as err:
        read_recording(path)
    assert str(path) in str(err.value) and reason in str(err.value)


def test_reader_rejects_foreign_files(good, tmp_path):
    cases = {
        "missing.npz": None,
        "text.npz": b"scene,positions\n1,2\n",
        "tracks.npz": lambda p: np.savez(p, positions=np.zeros((3, 2, 2))),
        "header_not_json.npz": lambda p: np.savez(p, header=np.frombuffer(b"\xff\xfe{", np.uint8)),
        "header_float.npz": lambda p: np.savez(p, header=np.zeros(3)),
        "pickled.npz": lambda p: np.savez(p, header=np.array([{"format": FORMAT}], dtype=object)),
        "bare.npy": lambda p: np.save(p, np.zeros(3)),
        "truncated.npz": good.read_bytes()[: len(good.read_bytes()) // 2],
    }
    for name, content in cases.items():
        path = tmp_path / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        elif content is not None:
            with open(path, "wb") as fh:
                content(fh)
        with pytest.raises(RecordingError) as err:
            read_recording(path)
        assert str(path) in str(err.value), name


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_reader_never_fails_other_than_with_a_recording_error(good, tmp_path, data):
    """Random truncations, byte flips and junk: read_recording either succeeds or raises RecordingError."""
    raw = bytearray(good.read_bytes())
    kind = data.draw(st.sampled_from(["truncate", "flip", "junk", "member"]))
    if kind == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    elif kind == "flip":
        for _ in range(data.draw(st.integers(1, 8))):
            i = data.draw(st.integers(0, len(raw) - 1))
            raw[i] ^= data.draw(st.integers(1, 255))
    elif kind == "junk":
        raw = bytearray(data.draw(st.binary(max_size=300)))
    else:  # a valid zip whose header member holds random bytes
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            arr = np.frombuffer(data.draw(st.binary(max_size=200)), np.uint8)
            member = io.BytesIO()
            np.save(member, arr)
            z.writestr("header.npy", member.getvalue())
        raw = bytearray(buf.getvalue())
    path = tmp_path / "fuzz.npz"
    path.write_bytes(bytes(raw))
    try:
        rec = read_recording(path)
    except RecordingError as err:
        assert str(path) in str(err)
    else:
        assert rec.num_steps == 6  # a flip that hit nothing that matters


def test_recorded_episode_fixture_has_all_layers(tmp_path):
    rec = read_recording(record_episode(tmp_path / "ep.npz", steps=14))
    assert rec.layers == ("goals", "robot", "plan", "predictions", "examples")
    f = rec.frame(13)
    assert f.predictions.modes.shape[1:] == (20, 12, 2)
    assert np.isfinite(rec.metric("min_fde_m")[-2:]).all() and np.isnan(rec.metric("min_fde_m")[0])
