"""Perception (range, occlusion, drops, noise), the track history and the static map, against brute force."""

import numpy as np
import pytest

from env_scenes import EMPTY_ROOM
from testbed.env.perception import PeopleFrame, Perception, PerceptionConfig, TrackHistory
from testbed.env.static_map import StaticMap
from testbed.scene import parse_scene

ROOM = parse_scene(EMPTY_ROOM, "room")


def test_range_and_occlusion():
    p = Perception(ROOM, PerceptionConfig(sensor_range=4.0, occlusion=True))
    robot = np.array([2.0, 4.0])
    pts = np.array([[7.0, 4.0],    # behind the pillar at (5, 4): hidden
                    [5.0, 5.5],    # in view
                    [6.5, 4.0],    # hidden, within range
                    [2.0, 7.9],    # in range
                    [9.0, 1.0]])   # out of range
    assert p.visible(robot, pts).tolist() == [False, True, False, True, False]
    p2 = Perception(ROOM, PerceptionConfig(sensor_range=100.0, occlusion=False))
    assert p2.visible(robot, pts).all()
    # brute force: line of sight by dense sampling against the pillar disc
    rng = np.random.default_rng(0)
    q = rng.uniform([0, 0], [10, 8], (200, 2))
    t = np.linspace(0, 1, 2001)[:, None, None]
    seg = robot + t * (q - robot)
    pillar = (np.linalg.norm(seg - [5.0, 4.0], axis=-1) <= 0.5).any(0)
    wall = ((np.abs(seg[..., 0] - 8.0) <= 0.1) & (seg[..., 1] >= 5.0)).any(0)
    inside = np.linalg.norm(q - robot, axis=1) <= 4.0
    got = p.visible(robot, q)
    expect = inside & ~pillar & ~wall
    assert (got == expect).mean() > 0.99  # sampling can miss a grazing line


def test_drops_and_noise_statistics():
    cfg = PerceptionConfig(sensor_range=50.0, occlusion=False, noise_std=0.1, drop_probability=0.3)
    p = Perception(ROOM, cfg)
    rng = np.random.default_rng(1)
    ids = np.arange(2000)
    pos = np.tile([[1.0, 1.0]], (2000, 1))
    det = p.detect([0.5, 0.5], ids, pos, np.full(2000, 0.25), rng)
    assert abs(len(det.ids) / 2000 - 0.7) < 0.04
    err = det.positions - 1.0
    assert abs(err.std() - 0.1) < 0.01 and abs(err.mean()) < 0.01
    assert np.all(np.diff(det.ids) > 0)
    exact = Perception(ROOM, PerceptionConfig(occlusion=False)).detect([0.5, 0.5], ids[:5], pos[:5], np.full(5, 0.2), rng)
    np.testing.assert_array_equal(exact.positions, pos[:5])


def test_bad_perception_config():
    with pytest.raises(ValueError, match="drop_probability"):
        PerceptionConfig(drop_probability=1.0)
    with pytest.raises(ValueError, match="sensor_range"):
        PerceptionConfig(sensor_range=0.0)


def test_track_history_nearest_against_loops():
    rng = np.random.default_rng(2)
    h = TrackHistory(9)
    frames = []
    for t in range(12):
        ids = np.sort(rng.choice(30, size=rng.integers(0, 10), replace=False))
        f = PeopleFrame(ids, rng.uniform(0, 10, (len(ids), 2)), np.full(len(ids), 0.25))
        frames.append(f)
        h.push(f)
    robot = np.array([5.0, 5.0])
    past, mask, radii, ids, latest = h.nearest(robot, 6, 9)
    window = frames[-9:]
    latest_of = {}
    for k, f in enumerate(window):
        for i, p in zip(f.ids, f.positions):
            latest_of[int(i)] = (k, p)
    order = sorted(latest_of, key=lambda i: (np.linalg.norm(latest_of[i][1] - robot), i))[:6]
    assert ids[: len(order)].tolist() == order and (ids[len(order):] == -1).all()
    for slot, i in enumerate(order):
        for k, f in enumerate(window):
            hit = np.flatnonzero(f.ids == i)
            assert mask[slot, k] == bool(len(hit))
            if len(hit):
                np.testing.assert_array_equal(past[slot, k], f.positions[hit[0]])
            else:
                assert (past[slot, k] == 0).all()


def test_static_map_rays_segments_patch_and_geodesic():
    m = StaticMap(ROOM, 0.3)
    o = np.array([2.0, 4.0])
    rays = m.rays(o, 8, 6.0)
    assert rays[0] == pytest.approx(2.5)            # +x: the pillar surface at x = 4.5
    assert rays[4] == pytest.approx(2.0)            # -x: the west wall
    assert rays[2] == pytest.approx(4.0)            # +y: the north wall at y = 8
    assert rays[6] == pytest.approx(4.0)
    # brute-force ray marching with the exact clearance
    for k, ang in enumerate(2 * np.pi * np.arange(8) / 8):
        s = np.linspace(0, 6.0, 60001)
        pts = o + s[:, None] * [np.cos(ang), np.sin(ang)]
        hit = np.flatnonzero(m.clearance(pts) <= 0)
        assert rays[k] == pytest.approx(s[hit[0]] if len(hit) else 6.0, abs=2e-4)
    a, b = np.array([3.0, 3.0]), np.array([7.0, 5.2])
    t = np.linspace(0, 1, 20001)[:, None]
    assert m.segment_clearance(a, b) == pytest.approx(m.clearance(a + t * (b - a)).min(), abs=1e-3)
    patch = m.patch(np.array([5.0, 4.0]), 9, 0.25)
    off = (np.arange(9) - 4) * 0.25
    gx, gy = np.meshgrid(5.0 + off, 4.0 + off)
    inside = np.hypot(gx - 5, gy - 4) <= 0.5
    assert (patch.astype(bool) == inside).mean() > 0.95
    edge = m.patch(np.array([0.2, 0.2]), 4, 0.25)
    assert edge[0, 0] == 1.0  # outside the bounds
    field = m.goal_field(np.array([8.0, 4.0]))
    start = np.array([2.0, 4.0])  # the pillar blocks the straight line
    d = m.shortest_length(start, field)
    # brute force: the shortest path around a disc of radius 0.8 (pillar + robot) between two points
    R, A, B, c = 0.8, start, np.array([8.0, 4.0]), np.array([5.0, 4.0])
    la, lb = np.sqrt(np.sum((A - c) ** 2) - R * R), np.sqrt(np.sum((B - c) ** 2) - R * R)
    arc = R * (np.pi - np.arccos(R / 3.0) * 2)
    exact = la + lb + arc
    assert exact <= d <= exact * 1.04
    free = np.array([[1.0, 1.0], [1.0, 7.0]])
    assert m.shortest_length(free[0], m.goal_field(free[1])) == pytest.approx(6.0)


def test_sampler_never_crosses_components():
    data = {**EMPTY_ROOM, "name": "split", "obstacles": [{"type": "rectangle", "center": [5.0, 4.0], "size": [0.4, 8.0]}]}
    m = StaticMap(parse_scene(data, "split"), 0.3)
    rng = np.random.default_rng(0)
    for _ in range(20):
        s, g = m.sample_start_goal(rng, np.zeros((0, 2)), np.zeros(0), min_distance=1.0, max_distance=20.0)
        assert (s[0] < 5) == (g[0] < 5)
    with pytest.raises(RuntimeError, match="no start/goal"):
        m.sample_start_goal(rng, np.zeros((0, 2)), np.zeros(0), min_distance=30.0, max_distance=40.0, tries=5)
