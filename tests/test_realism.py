"""Realism measurements on hand-made tracks, and a CLI smoke run on tiny settings."""

import json
import math

import numpy as np
import pytest

from testbed.cli import main
from testbed.data import Tracks
from testbed.data.tracks import PER_STEP, PER_TRACK
from testbed.experiments.realism import completion, obstacle_penetration, pedestrian_overlap, tracks_from_step
from testbed.scene import Bounds, Rectangle, Scene


def test_completion_counts_the_first_half_cohort():
    T = 10
    mask = np.zeros((T, 4), bool)
    mask[0:4, 0] = True   # appears at 0, leaves at 3: arrived
    mask[2:10, 1] = True  # appears at 2, still there at the end: not arrived
    mask[4:7, 2] = True   # appears at 4, leaves: arrived
    mask[6:10, 3] = True  # appears at 6 (second half): not judged
    share, n = completion(Tracks(np.zeros((T, 4, 2)), mask, np.arange(4)))
    assert n == 3 and np.isclose(share, 2 / 3)
    share, n = completion(Tracks(np.zeros((T, 4, 2)), mask, np.arange(4)), before_step=1)
    assert n == 1 and share == 1.0


def test_obstacle_penetration_exact():
    scene = Scene("box", Bounds(0, 0, 10, 10), obstacles=(Rectangle((5.0, 5.0), (2.0, 2.0)),))
    # Disc of radius 0.3 at x = 3.8: clearance to the box face at x = 4 is 0.2 -> 0.1 m deep.
    # Disc of radius 0.2 at y = 0.15: 0.05 m through the bounds. Another one far from anything.
    pos = np.array([[[3.8, 5.0], [2.0, 0.15], [8.0, 8.0]]])
    tracks = Tracks(pos, np.ones((1, 3), bool), np.arange(3), meta={"radius": np.array([0.3, 0.2, 0.25])})
    assert np.isclose(obstacle_penetration(scene, tracks), 0.1)
    tracks.mask[0, 0] = False
    assert np.isclose(obstacle_penetration(scene, tracks), 0.05)
    tracks.mask[0, 1] = False
    assert obstacle_penetration(scene, tracks) == 0.0


def test_pedestrian_overlap():
    pos = np.array([[[0.0, 0.0], [0.5, 0.0], [5.0, 5.0]], [[0.0, 0.0], [0.58, 0.0], [0.6, 0.5]]])
    r = np.array([0.3, 0.3, 0.2])
    tracks = Tracks(pos, np.ones((2, 3), bool), np.arange(3), meta={"radius": r})
    p99, pmax = pedestrian_overlap(tracks)
    # Overlaps: step 0: 0.6 - 0.5 = 0.1; step 1: 0.6 - 0.58 = 0.02 (track 2 at distance 0.5 from
    # track 1 with r sum 0.5: touching, not overlapping).
    assert np.isclose(pmax, 0.1)
    assert 0.02 <= p99 <= 0.1
    far = Tracks(pos[:1] * 10, np.ones((1, 3), bool), np.arange(3), meta={"radius": r})
    assert pedestrian_overlap(far) == (0.0, 0.0)


def test_tracks_from_step_drops_gone_tracks_and_cuts_per_step_meta():
    mask = np.array([[1, 1, 0], [1, 0, 0], [0, 0, 1]], bool)
    robot = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])  # (T, 2): one row per step
    meta = {"radius": np.array([0.2, 0.25, 0.3]), "robot_positions": robot,
            PER_TRACK: ["radius"], PER_STEP: ["robot_positions"]}
    cut = tracks_from_step(Tracks(np.zeros((3, 3, 2)), mask, np.array([7, 8, 9]), meta=meta), 1)
    assert cut.ids.tolist() == [7, 9] and cut.num_steps == 2
    assert cut.frame0 == 10  # ETH-UCY frames: 10 per step
    np.testing.assert_array_equal(cut.meta["radius"], [0.2, 0.3])
    np.testing.assert_array_equal(cut.meta["robot_positions"], robot[1:])


def test_realism_cli_smoke(tmp_path, capsys):
    from testbed.experiments.realism import default_data_dir

    if not (default_data_dir() / "eth.txt").exists():
        pytest.skip(f"real data not present at {default_data_dir()} (../shared/data/eth_ucy)")
    out = tmp_path / "real"
    code = main(["realism", "--duration", "12", "--warmup", "2", "--out", str(out),
                 "--scenes", "corridor_bidirectional,bottleneck_door"])
    assert code == 0
    data = json.loads((out / "realism.json").read_text())
    assert [s["name"] for s in data["scenes"]] == ["corridor_bidirectional", "bottleneck_door"]
    scene = data["scenes"][0]
    for key in ("speed_mean", "speed_median", "speed_p10", "speed_p90", "standing_share", "turning_mean_deg",
                "density_mean", "nn_distance_median", "arrival_share", "completion", "penetration_max", "checks"):
        assert key in scene
    assert set(data["real"]) == {"eth", "hotel", "zara1"}
    assert math.isclose(data["real"]["eth"]["dt"], 0.4 * 10 / 6)
    assert 1.0 < data["real"]["eth"]["speed_mean"] < 1.8  # about 1.4 m/s at the true step
    assert (out / "motion_stats.png").stat().st_size > 0 and (out / "realism.md").exists()
    assert "HOTEL" in capsys.readouterr().out


def test_realism_cli_rejects_bad_duration(tmp_path, capsys):
    assert main(["realism", "--duration", "5", "--warmup", "10", "--out", str(tmp_path)]) == 2
    assert "--warmup" in capsys.readouterr().err
