"""The viewer without a browser: geometry helpers, what each layer sends to viser, replay, HTML export, CLI."""

from __future__ import annotations

import time

import numpy as np
import pytest
import shapely

from testbed.cli import main
from testbed.viz import meshes
from testbed.data.recording import Frame, InContextExamples, Predictions
from testbed.data.recording_reader import read_recording
from testbed.viz.replay import ReplayController, export_html
from testbed.viz.viewer import EpisodeViewer, ViewerConfig, metrics_markdown, pick_pedestrian
from tests.viz_episodes import record_episode, yard_scene

viser = pytest.importorskip("viser")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return read_recording(record_episode(tmp_path_factory.mktemp("ep") / "ep.npz", steps=16))


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


# -- geometry ----------------------------------------------------------------------------------------

def _area(tris):
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    u, v = b - a, c - a
    return 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]).sum()


def test_triangulation_covers_polygon_with_hole():
    ring = shapely.box(0, 0, 4, 3).difference(shapely.box(1, 1, 2, 2))
    tris = meshes.triangulate(ring)
    assert _area(tris) == pytest.approx(ring.area)
    centroids = tris.mean(axis=1)
    assert not shapely.box(1, 1, 2, 2).contains(shapely.points(centroids)).any()  # nothing in the hole


def test_extrusion_has_cap_at_height_and_walls_down_to_the_floor():
    poly = shapely.Polygon([(0, 0), (3, 0), (3, 2), (1.5, 0.8), (0, 2)])  # concave
    v, f = meshes.extrude(poly, 1.2)
    assert f.max() == len(v) - 1 and v[:, 2].min() == 0.0 and v[:, 2].max() == pytest.approx(1.2)
    tri = v[f]
    top = tri[(tri[:, :, 2] > 1.19).all(1)][:, :, :2]
    assert _area(top) == pytest.approx(poly.area)
    walls = len(f) - len(top)
    assert walls == 2 * (len(poly.exterior.coords) - 1)


def test_unit_cylinder_spans_radius_one_height_one():
    v, f = meshes.unit_cylinder(12)
    assert np.allclose(np.linalg.norm(v[:-1, :2], axis=1), 1) and set(v[:, 2]) == {0.0, 1.0}
    assert f.shape == (36, 3) and f.max() == len(v) - 1


def test_colour_helpers():
    assert (meshes.flow_colors([-1, 0, 10]) == [meshes.NO_FLOW, meshes.FLOW_PALETTE[0], meshes.FLOW_PALETTE[0]]).all()
    slow, fast = meshes.speed_colors([0.0, 2.0])
    assert slow.sum() < fast.sum()
    best, worst = meshes.rank_colors(np.array([0, 3]), 4)
    assert best[0] > best[2] and worst[2] > worst[0]
    assert (meshes.fade(np.array([[0, 0, 0]]), 1.0) == [245, 245, 245]).all()


def test_pick_pedestrian_returns_first_cylinder_on_the_ray():
    positions = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 5.0]])
    radii = np.full(3, 0.25)
    down = pick_pedestrian(np.array([3.0, 0.1, 10.0]), np.array([0, 0, -1.0]), positions, radii, 1.7)
    assert down == 1
    along = pick_pedestrian(np.array([-5.0, 0.0, 1.0]), np.array([1.0, 0, 0]), positions, radii, 1.7)
    assert along == 0  # both 0 and 1 are on the ray; 0 is nearer
    assert pick_pedestrian(np.array([10.0, 10.0, 10.0]), np.array([0, 0, -1.0]), positions, radii, 1.7) is None
    assert pick_pedestrian(np.array([-5.0, 0.0, 3.0]), np.array([1.0, 0, 0]), positions, radii, 1.7) is None  # above heads


# -- drawing -----------------------------------------------------------------------------------------

def test_update_draws_every_layer(server, recording):
    viewer = EpisodeViewer(server, recording.scene, robot=recording.robot, options=ViewerConfig(max_modes=3))
    frame = recording.frame(recording.num_steps - 1)
    viewer.seed_history(recording.frame(s) for s in range(frame.step - 3, frame.step))
    viewer.update(frame)
    n = len(frame.ids)
    peds = viewer._peds
    np.testing.assert_allclose(peds.batched_positions[:n, :2], frame.positions, atol=1e-5)
    np.testing.assert_allclose(peds.batched_scales[:n, 0], frame.radii, atol=1e-6)
    assert not peds.batched_scales[n:].any()  # unused instances are invisible
    p, K, t, _ = frame.predictions.modes.shape
    assert viewer._predictions.handle.points.shape == (p * t, 2, 3)  # the most likely mode of each
    assert viewer._trails.handle.visible and len(viewer._trails.handle.points) > 0
    assert viewer._robot.visible and np.allclose(viewer._robot.position[:2], frame.robot_position)
    assert np.allclose(viewer._sensor.position[:2], frame.robot_position)
    assert len(viewer._plan.handle.points) == len(frame.plan)  # robot -> first point, ... -> last point
    assert viewer._examples.handle is None and not viewer._labels

    ped = int(frame.examples.query[0])
    viewer.select(ped)
    mine = frame.examples.of(ped)
    length = frame.examples.trajectories.shape[1]
    assert viewer._examples.handle.points.shape == (len(mine) * (length - 1), 2, 3)
    assert len(viewer._labels) == len(mine) and viewer._labels[0].text.startswith("#1")
    sel_row = int(np.flatnonzero(frame.ids == ped)[0])
    assert tuple(peds.batched_colors[sel_row]) == (255, 215, 0)
    assert viewer._gui["pick"].value == str(ped) and "4 examples" in viewer._gui["pick_info"].content
    assert "min_fde_m" in viewer._gui["metrics"].content
    assert viewer._predictions.handle.points.shape == (((p - 1) + K) * t, 2, 3)  # all K of the picked one
    viewer._gui["all_modes"].value = True
    viewer._apply_gui()
    assert viewer._predictions.handle.points.shape == (((p - 1) * 3 + K) * t, 2, 3)

    viewer._gui["examples"].value = False
    viewer._gui["predictions"].value = False
    viewer._gui["color_by"].value = "speed"
    viewer._apply_gui()
    assert not viewer._examples.handle.visible and not viewer._predictions.handle.visible
    speed_rgb = meshes.speed_colors(np.linalg.norm(frame.velocities, axis=1))
    others = frame.ids != ped
    assert (peds.batched_colors[:n][others] == speed_rgb[others]).all()
    viewer.select(None)
    assert not viewer._labels and not viewer._highlight.handle.visible


def test_trails_follow_consecutive_steps_and_restart_after_a_jump(server, recording):
    viewer = EpisodeViewer(server, recording.scene, options=ViewerConfig(trail_steps=4), gui=False)
    for s in range(6):
        viewer.update(recording.frame(s))
    segs = viewer._trails.handle.points
    expected = sum(len(np.intersect1d(recording.frame(s).ids, recording.frame(s + 1).ids)) for s in range(1, 5))
    assert len(segs) == expected
    viewer.update(recording.frame(12))  # a jump: no history
    assert not viewer._trails.handle.visible


def test_capacity_grows_beyond_the_scene_cap(server):
    scene = yard_scene()
    viewer = EpisodeViewer(server, scene, gui=False)
    n = viewer._capacity + 5
    rng = np.random.default_rng(0)
    frame = Frame(0, 0.0, np.arange(n), rng.uniform(1, 9, (n, 2)), np.zeros((n, 2)), np.full(n, 0.25),
                  np.zeros(n, np.int32), np.zeros(n, bool))
    viewer.update(frame)
    assert viewer._capacity >= n and (viewer._peds.batched_scales[:n, 2] > 0).all()


def test_two_hundred_people_with_predictions_are_all_drawn(server):
    """Frames of 200 people with K=20 modes of 12 steps each: every body is drawn, and (default
    view) each person's most likely mode as 12 segments from the present position."""
    scene = yard_scene()
    viewer = EpisodeViewer(server, scene, options=ViewerConfig(max_modes=20))
    rng = np.random.default_rng(1)
    n = 200
    for s in range(6):
        ids = np.arange(n)
        pos = rng.uniform(1, 15, (n, 2))
        modes = pos[:, None, None] + np.cumsum(rng.normal(0, 0.3, (n, 20, 12, 2)), axis=2)
        frame = Frame(s, 0.4 * s, ids, pos, rng.normal(size=(n, 2)), np.full(n, 0.25), rng.integers(0, 3, n),
                      np.zeros(n, bool), predictions=Predictions(ids, modes),
                      examples=InContextExamples(np.zeros(4, np.int64), rng.uniform(1, 15, (4, 21, 2)), np.arange(4)))
        viewer.update(frame)
    assert viewer._capacity >= n and (viewer._peds.batched_scales[:n, 2] > 0).all()
    assert viewer._predictions.handle is not None and len(viewer._predictions.handle.points) == n * 12
    viewer.select(0)


def test_mode_likelihoods_favour_the_mode_most_others_agree_with():
    from testbed.viz.viewer import mode_likelihoods, prediction_segments

    rng = np.random.default_rng(0)
    line = np.cumsum(np.full((12, 2), 0.4), axis=0)
    modes = np.stack([line + rng.normal(0, 0.05, line.shape) for _ in range(5)] + [line * [1, -1]])[None]  # (1, 6, 12, 2)
    like = mode_likelihoods(modes)
    assert like.shape == (1, 6) and np.isclose(like.sum(), 1.0)
    assert like[0, 5] < like[0, :5].min()  # the outlier mode is the least likely
    segs, cols = prediction_segments(modes, np.zeros((1, 2)), np.array([[10, 20, 30]]), np.array([False]))
    assert segs.shape == (12, 2, 3) and cols.dtype == np.uint8
    np.testing.assert_allclose(segs[:, 1, :2], modes[0, np.argmax(like[0])], atol=1e-6)
    segs, cols = prediction_segments(modes, np.zeros((1, 2)), np.array([[10, 20, 30]]), np.array([False]),
                                     all_modes=True, max_modes=6)
    first = cols.reshape(6, 12, 2, 3)[:, 0, 0].astype(int).sum(axis=1)  # fainter (closer to white) = less likely
    assert first[5] > first[:5].max()


def test_metrics_markdown_lists_metrics_and_outcome(recording):
    text = metrics_markdown(recording.frame(15), "collision")
    assert "| step | 15 |" in text and "| outcome | collision |" in text and "min_ade_m" in text
    assert "| min_fde_m | - |" in metrics_markdown(recording.frame(0))  # NaN before any future is known


def test_replay_steps_seeks_and_plays(server, recording):
    viewer = EpisodeViewer(server, recording.scene, robot=recording.robot)
    replay = ReplayController(server, viewer, recording, speed=8.0)
    try:
        assert viewer.frame.step == 0
        replay.seek(5)
        assert viewer.frame.step == 5 and replay._timeline.value == 5
        assert len(viewer._history) == min(viewer.options.trail_steps, 5) + 1  # rebuilt after the jump
        replay.seek(999)
        assert viewer.frame.step == recording.num_steps - 1
        replay.seek(0)
        replay.play()
        deadline = time.time() + 10
        while viewer.frame.step < 3 and time.time() < deadline:
            time.sleep(0.05)
        replay.pause()
        assert viewer.frame.step >= 3
    finally:
        replay.close()


def test_export_html_is_standalone(tmp_path, recording):
    out = export_html(recording, tmp_path / "ep.html", options=ViewerConfig(max_modes=2))
    text = out.read_text()
    assert text.startswith("<!") and "window.__VISER_EMBED_DATA__=" in text
    assert "http://" not in text.split("window.__VISER_EMBED_DATA__=")[1][:200]
    assert 0.5e6 < out.stat().st_size < 20e6


def test_view_cli_serves_and_exports(tmp_path, recording, capsys):
    assert main(["view", recording.path, "--port", "0", "--no-block", "--paused", "--start", "-1"]) == 0
    out = capsys.readouterr().out
    assert "viewer at http://127.0.0.1:" in out and "layers: goals, robot, plan, predictions, examples" in out
    assert main(["view", recording.path, "--export-html", str(tmp_path / "x.html"), "--max-modes", "1"]) == 0
    assert (tmp_path / "x.html").stat().st_size > 0
    bad = tmp_path / "bad.npz"
    bad.write_text("no")
    assert main(["view", str(bad)]) == 2
    assert f"{bad}: not a readable npz file" in capsys.readouterr().err
