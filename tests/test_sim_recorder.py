"""Recorder metadata: per-track and per-step entries are labelled, so slicing tracks can not
confuse them (the robot's (T, 2) positions when T happens to equal the number of tracks P)."""

import numpy as np
import pytest

from testbed.data.formats import read_npz, write_npz
from testbed.data.tracks import PER_STEP, PER_TRACK, Tracks
from testbed.sim.recorder import TrackRecorder


def _recording(T: int = 4, P: int = 4) -> Tracks:
    """T frames of P people (all present throughout) and a robot; T == P by default."""
    rec = TrackRecorder(0.4, ["a", "b"], "unit")
    ids = np.arange(P)
    for t in range(T):
        rec.record(ids, np.stack([ids + 0.1 * t, np.zeros(P)], 1), ids % 2, 0.2 + 0.01 * ids,
                   1.0 + 0.1 * ids, np.full(P, -1), robot_position=np.array([t, 10.0 + t]))
    return rec.tracks()


def test_select_slices_per_track_meta_and_keeps_per_step_meta_when_T_equals_P():
    tr = _recording()
    assert tr.num_steps == tr.num_tracks == 4
    assert set(tr.meta[PER_TRACK]) == {"flow", "radius", "preferred_speed", "group"}
    assert tr.meta[PER_STEP] == ["robot_positions"]
    sub = tr.select(np.array([3, 1]))
    np.testing.assert_array_equal(sub.meta["robot_positions"], tr.meta["robot_positions"])  # (T, 2) untouched
    np.testing.assert_allclose(sub.meta["radius"], [0.23, 0.21])
    np.testing.assert_array_equal(sub.meta["flow"], [1, 1])
    np.testing.assert_array_equal(sub.ids, [3, 1])


def test_from_step_slices_per_step_meta_only():
    tr = _recording()
    late = tr.from_step(2)
    assert late.num_steps == 2 and late.frame0 == 20
    np.testing.assert_array_equal(late.meta["robot_positions"], [[2, 12], [3, 13]])
    np.testing.assert_array_equal(late.meta["radius"], tr.meta["radius"])  # per-track: all tracks kept


def test_attributes_are_those_of_first_sight():
    rec = TrackRecorder()
    rec.record(np.array([5]), np.zeros((1, 2)), np.array([1]), np.array([0.2]), np.array([1.1]), np.array([-1]))
    rec.record(np.array([5, 7]), np.zeros((2, 2)), np.array([0, 2]), np.array([0.3, 0.25]), np.array([9.0, 1.3]),
               np.array([4, 4]))
    tr = rec.tracks()
    np.testing.assert_array_equal(tr.ids, [5, 7])
    np.testing.assert_array_equal(tr.meta["flow"], [1, 2])
    np.testing.assert_allclose(tr.meta["preferred_speed"], [1.1, 1.3])
    np.testing.assert_array_equal(tr.meta["group"], [-1, 4])
    assert tr.meta["flow"].dtype == np.int64 and tr.meta["radius"].dtype == np.float64
    assert tr.mask.tolist() == [[True, False], [True, True]]


def test_labels_survive_npz_round_trip(tmp_path):
    tr = _recording()
    write_npz(tr, tmp_path / "t.npz")
    back = read_npz(tmp_path / "t.npz")
    assert list(back.meta[PER_TRACK]) == list(tr.meta[PER_TRACK])
    sub = back.select(np.array([0]))
    assert sub.meta["robot_positions"].shape == (4, 2)


def test_listed_entry_with_wrong_length_is_rejected():
    with pytest.raises(ValueError, match="robot_positions"):
        Tracks(np.zeros((3, 2, 2)), np.ones((3, 2), bool), np.arange(2),
               meta={"robot_positions": np.zeros((2, 2)), PER_STEP: ["robot_positions"]})


def test_unlabelled_meta_falls_back_to_the_length_rule():
    tr = Tracks(np.zeros((5, 3, 2)), np.ones((5, 3), bool), np.arange(3),
                meta={"radius": np.array([0.1, 0.2, 0.3]), "per_file": np.arange(5)})
    sub = tr.select(np.array([2]))
    np.testing.assert_array_equal(sub.meta["radius"], [0.3])
    np.testing.assert_array_equal(sub.meta["per_file"], np.arange(5))
