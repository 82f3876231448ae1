"""Per-scene behaviour: every knob of the [behaviour] table (and the per-flow speed scale, burst
schedules and attractor release times) is validated, and moves the motion statistic it should."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.experiments.motion_stats import motion_statistics
from testbed.experiments.realism import pedestrian_overlap, tracks_from_step
from testbed.scene import BEHAVIOUR_LIMITS, GROUP_FORMATIONS, Behaviour, SceneError
from testbed.scene import parse_scene, scene_to_dict
from testbed.sim.simulator import Simulator


def corridor(behaviour: dict | None = None, *, length=24.0, width=4.0, rate=0.35, group_share=0.0,
             flows=None, attractors=None, regions=None, obstacles=None) -> dict:
    """A bidirectional corridor as a TOML-shaped dict."""
    data = {
        "name": "behaviour_corridor",
        "bounds": {"xmin": 0.0, "ymin": 0.0, "xmax": length, "ymax": width},
        "regions": {
            "west": {"type": "rectangle", "center": [0.9, width / 2], "size": [1.5, width - 0.6]},
            "east": {"type": "rectangle", "center": [length - 0.9, width / 2], "size": [1.5, width - 0.6]},
            **(regions or {}),
        },
        "flows": flows if flows is not None else [
            {"name": "eastbound", "source": "west", "sink": "east", "rate": rate, "group_share": group_share},
            {"name": "westbound", "source": "east", "sink": "west", "rate": rate, "group_share": group_share},
        ],
        "sim": {"max_population": 200, "initial_population": 10},
    }
    if behaviour:
        data["behaviour"] = behaviour
    if attractors:
        data["attractors"] = attractors
    if obstacles:
        data["obstacles"] = obstacles
    return data


def run(data: dict, duration=120.0, seed=0, warmup=30.0):
    sim = Simulator(parse_scene(data, "test"), seed=seed)
    tracks = sim.run(duration)
    return sim, tracks_from_step(tracks, int(warmup / 0.4))


# -- the table --------------------------------------------------------------------------------


def test_defaults_are_the_original_behaviour():
    scene = parse_scene(corridor())
    assert scene.behaviour == Behaviour()
    assert all(f.speed_scale == 1.0 and f.schedule_period == 0.0 for f in scene.flows)
    # a scene written out and read back keeps its behaviour
    data = corridor({"linger_share": 0.2, "side_preference": -1.0, "group_formation": "file"})
    assert parse_scene(scene_to_dict(parse_scene(data))).behaviour == parse_scene(data).behaviour


@settings(max_examples=150, deadline=None)
@given(key=st.sampled_from(sorted(BEHAVIOUR_LIMITS)), value=st.floats(-1e3, 1e3, allow_nan=False))
def test_numeric_knobs_are_range_checked(key, value):
    lo, hi = BEHAVIOUR_LIMITS[key]
    data = corridor({key: value})
    if lo <= value <= hi:
        assert getattr(parse_scene(data).behaviour, key) == pytest.approx(value)
    else:
        with pytest.raises(SceneError) as err:
            parse_scene(data, "s.toml")
        assert str(err.value).startswith(f"s.toml: behaviour.{key}: must be")


@settings(max_examples=60, deadline=None)
@given(value=st.one_of(st.text(max_size=12), st.integers(), st.booleans(), st.none()))
def test_group_formation_is_a_known_word(value):
    data = corridor({"group_formation": value} if value is not None else {"group_formation": []})
    if value in GROUP_FORMATIONS:
        assert parse_scene(data).behaviour.group_formation == value
    else:
        with pytest.raises(SceneError, match="behaviour.group_formation"):
            parse_scene(data, "s.toml")


@pytest.mark.parametrize("table, field", [
    ({"linger_shar": 0.1}, "behaviour.linger_shar: unknown key; did you mean 'linger_share'?"),
    ({"side_preference": "left"}, "behaviour.side_preference: expected a number"),
    ({"hesitation_rate": float("nan")}, "behaviour.hesitation_rate: must be finite"),
])
def test_bad_behaviour_names_field_and_value(table, field):
    with pytest.raises(SceneError) as err:
        parse_scene(corridor(table), "x.toml")
    assert field in str(err.value)


def test_flow_schedule_and_speed_scale_are_validated():
    bad = corridor(flows=[{"name": "a", "source": "west", "sink": "east", "rate": 0.3, "schedule_period": 60.0,
                           "schedule_open": 90.0}])
    with pytest.raises(SceneError, match=r"flows\[0\].schedule_open: must lie in \(0, schedule_period"):
        parse_scene(bad, "x.toml")
    bad = corridor(flows=[{"name": "a", "source": "west", "sink": "east", "rate": 0.3, "schedule_open": 9.0}])
    with pytest.raises(SceneError, match=r"flows\[0\].schedule_period: must be > 0"):
        parse_scene(bad, "x.toml")
    bad = corridor(flows=[{"name": "a", "source": "west", "sink": "east", "rate": 0.3, "speed_scale": 0.0}])
    with pytest.raises(SceneError, match=r"flows\[0\].speed_scale: must be >= 0.2"):
        parse_scene(bad, "x.toml")


# -- effects on motion ------------------------------------------------------------------------


def still_share(tracks) -> float:
    return motion_statistics(tracks).still_share


def test_lingering_raises_the_standing_share_and_lowers_speed():
    _, base = run(corridor())
    _, linger = run(corridor({"linger_share": 0.4, "linger_time_mean": 20.0}))
    assert still_share(linger) > still_share(base) + 0.05
    assert motion_statistics(linger).speed_mean < motion_statistics(base).speed_mean - 0.1


def test_hesitation_raises_the_standing_share():
    _, base = run(corridor())
    _, hes = run(corridor({"hesitation_rate": 0.1, "hesitation_time": 3.0}))
    assert motion_statistics(hes).standing_share > motion_statistics(base).standing_share + 0.04


def test_wandering_moves_standing_people_around_their_spot():
    sim_still, _ = run(corridor({"linger_share": 1.0, "linger_time_mean": 60.0, "linger_time_std": 0.0}), 60.0)
    sim_wander, _ = run(corridor({"linger_share": 1.0, "linger_time_mean": 60.0, "linger_time_std": 0.0,
                                  "wander_radius": 1.5}), 60.0)

    def spread(sim):
        a = sim.agents
        paused = a.pause_left > 0
        return np.linalg.norm(a.stand_point[paused] - a.anchor[paused], axis=1)

    assert np.all(spread(sim_still) == 0)
    s = spread(sim_wander)
    assert s.max() > 0.3 and s.max() <= 1.5 + 1e-9


def lateral_offset(tracks, flow_name: str, width: float) -> float:
    """Mean signed distance [m] of a flow's walkers to the right of the corridor's centre line,
    relative to their walking direction (eastbound: south is right)."""
    flow = tracks.meta["flow"] == tracks.meta["flow_names"].index(flow_name)
    y = tracks.positions[..., 1][:, flow]
    m = tracks.mask[:, flow]
    offset = width / 2 - y[m]
    return float(offset.mean() if flow_name == "eastbound" else -offset.mean())


def test_side_preference_sets_the_passing_side():
    kw = dict(rate=0.5)
    _, right = run(corridor({"side_preference": 1.0}, **kw), 150.0)
    _, left = run(corridor({"side_preference": -1.0}, **kw), 150.0)
    for flow in ("eastbound", "westbound"):
        assert lateral_offset(right, flow, 4.0) > 0.1 > -0.1 > lateral_offset(left, flow, 4.0)


def mean_wall_clearance(tracks, width: float) -> float:
    y = tracks.positions[..., 1][tracks.mask]
    return float(np.minimum(y, width - y).mean())


def test_wall_preference_moves_people_towards_or_away_from_walls():
    kw = dict(rate=0.15, width=6.0)
    _, hug = run(corridor({"wall_preference": 1.0}, **kw))
    _, centre = run(corridor({"wall_preference": -1.0}, **kw))
    _, base = run(corridor(**kw))
    assert mean_wall_clearance(hug, 6.0) < mean_wall_clearance(base, 6.0) - 0.2
    assert mean_wall_clearance(centre, 6.0) > mean_wall_clearance(base, 6.0) + 0.1


def test_corner_cutting_shortens_routes_around_a_corner():
    # An L: people enter at the bottom left and leave at the top right around a block.
    data = {
        "name": "corner", "bounds": {"xmin": 0.0, "ymin": 0.0, "xmax": 12.0, "ymax": 12.0},
        "obstacles": [{"type": "rectangle", "center": [4.5, 7.5], "size": [9.0, 9.0]}],
        "regions": {"start": {"type": "rectangle", "center": [1.5, 1.0], "size": [2.0, 1.2]},
                    "goal": {"type": "rectangle", "center": [10.5, 11.0], "size": [2.0, 1.2]}},
        "flows": [{"name": "turn", "source": "start", "sink": "goal", "rate": 0.1}],
    }

    def path_length(beh):
        data["behaviour"] = beh
        _, tr = run(data, 150.0, warmup=0.0)
        steps = np.linalg.norm(np.diff(tr.positions, axis=0), axis=-1)
        both = tr.mask[1:] & tr.mask[:-1]
        per = np.where(both, steps, 0.0).sum(axis=0)
        done = tr.mask[0] == False  # noqa: E712 (whole tracks: appeared after the first frame)
        return float(np.median(per[done & (per > 5)]))

    assert path_length({"corner_cutting": 1.0}) < path_length({"corner_cutting": 0.0}) - 0.2


def pair_alignment(tracks) -> float:
    """Mean |cos| between a pair's separation and its walking direction (1: in file, 0: abreast)."""
    out = []
    group = tracks.meta["group"]
    for g in np.unique(group[group >= 0]):
        members = np.flatnonzero(group == g)
        if len(members) != 2:
            continue
        a, b = members
        both = tracks.mask[:, a] & tracks.mask[:, b]
        t = np.flatnonzero(both[1:] & both[:-1])
        if len(t) < 5:
            continue
        sep = tracks.positions[t, a] - tracks.positions[t, b]
        vel = tracks.positions[t + 1, a] + tracks.positions[t + 1, b] - tracks.positions[t, a] - tracks.positions[t, b]
        ok = np.linalg.norm(vel, axis=1) > 0.2
        cos = np.abs((sep[ok] * vel[ok]).sum(1)) / (np.linalg.norm(sep[ok], axis=1) * np.linalg.norm(vel[ok], axis=1) + 1e-9)
        out.extend(cos)
    return float(np.mean(out))


def groups_of_two(beh):
    data = corridor(beh, rate=0.15, width=6.0, flows=[
        {"name": "eastbound", "source": "west", "sink": "east", "rate": 0.15, "group_share": 1.0,
         "group_size": [2, 2]}])
    data["sim"]["initial_population"] = 0
    return data


def test_group_formation_abreast_or_in_file():
    _, abreast = run(groups_of_two({"group_formation": "abreast"}), 150.0, warmup=10.0)
    _, file_ = run(groups_of_two({"group_formation": "file"}), 150.0, warmup=10.0)
    assert pair_alignment(abreast) < 0.45 < 0.6 < pair_alignment(file_)


def test_group_cohesion_keeps_members_together():
    def member_gap(cohesion):  # pairs walking east through a dense westbound stream
        data = groups_of_two({"group_cohesion": cohesion})
        data["flows"].append({"name": "westbound", "source": "east", "sink": "west", "rate": 0.8})
        _, tr = run(data, 150.0, warmup=10.0)
        gaps = []
        group = tr.meta["group"]
        for g in np.unique(group[group >= 0]):
            a, b = np.flatnonzero(group == g)[:2]
            both = tr.mask[:, a] & tr.mask[:, b]
            gaps.extend(np.linalg.norm(tr.positions[both, a] - tr.positions[both, b], axis=1))
        return float(np.mean(gaps))

    assert member_gap(3.0) < member_gap(0.0) - 0.2


def test_flow_speed_scale_makes_a_flow_faster():
    data = corridor(rate=0.1)
    data["flows"][0]["speed_scale"] = 1.3
    data["flows"][1]["speed_scale"] = 0.7
    _, tr = run(data, 150.0)
    speed = np.linalg.norm(np.diff(tr.positions, axis=0), axis=-1) / 0.4
    valid = tr.mask[1:] & tr.mask[:-1]
    flow = tr.meta["flow"]
    fast = speed[:, flow == 0][valid[:, flow == 0]].mean()
    slow = speed[:, flow == 1][valid[:, flow == 1]].mean()
    assert fast > 1.5 * slow


def test_scheduled_flows_arrive_only_while_open():
    data = corridor(flows=[{"name": "burst", "source": "west", "sink": "east", "rate": 0.3,
                            "schedule_period": 40.0, "schedule_open": 8.0, "schedule_offset": 5.0}])
    data["sim"]["initial_population"] = 0
    sim = Simulator(parse_scene(data), seed=1)
    arrivals = []
    for _ in range(300):
        sim.spawner.arrivals_until(sim.time + 0.4)
        arrivals += [a.time for a in sim.spawner.queue]
        sim.spawner.queue.clear()
        sim.time += 0.4
    phase = (np.array(arrivals) - 5.0) % 40.0
    assert len(arrivals) > 20 and np.all(np.array(arrivals) >= 5.0) and np.all(phase <= 8.0 + 1e-9)
    assert len(arrivals) == pytest.approx(0.3 * 120, rel=0.35)  # the mean rate is kept


def test_attractor_release_times_send_waiting_people_off_together():
    data = corridor(flows=[{"name": "riders", "source": "west", "sink": "east", "rate": 0.2}],
                    regions={"platform": {"type": "rectangle", "center": [12.0, 2.0], "size": [6.0, 2.5]}},
                    attractors=[{"name": "platform", "region": "platform", "probability": 1.0, "dwell_mean": 2.0,
                                 "dwell_std": 0.5, "release_period": 50.0, "release_offset": 20.0}])
    data["sim"]["initial_population"] = 0
    sim = Simulator(parse_scene(data), seed=2)
    leave_times = []
    standing_before = np.zeros(0, bool)
    ids_before = np.zeros(0, np.int64)
    for _ in range(400):
        sim.step()
        ids, standing = sim.agents.ids, sim.agents.standing
        was = dict(zip(ids_before, standing_before))
        leave_times += [sim.time for i, s in zip(ids, standing) if was.get(i, False) and not s]
        ids_before, standing_before = ids.copy(), standing.copy()
    phase = (np.array(leave_times) - 20.0) % 50.0
    assert len(leave_times) > 10
    assert np.all(np.minimum(phase, 50.0 - phase) < 0.4 + 1e-6)


def test_every_knob_at_once_is_deterministic_and_keeps_bodies_apart():
    beh = {"linger_share": 0.2, "wander_radius": 0.8, "hesitation_rate": 0.05, "side_preference": 0.0,
           "wall_preference": 0.5, "corner_cutting": 0.5, "group_formation": "abreast", "group_cohesion": 2.0}
    data = corridor(beh, rate=0.5, group_share=0.3)
    (_, a), (_, b) = run(data, 90.0, seed=5), run(data, 90.0, seed=5)
    assert np.array_equal(np.nan_to_num(a.positions), np.nan_to_num(b.positions))
    p99, worst = pedestrian_overlap(a)
    assert p99 <= 0.05 and worst <= 0.10


@pytest.mark.parametrize("scene", ["station_concourse", "corridor_bidirectional", "bottleneck_door"])
def test_body_overlap_is_bounded_at_built_in_densities(scene):
    from scenes import load_builtin

    sim = Simulator(load_builtin(scene), seed=0)
    tracks = tracks_from_step(sim.run(100.0), 50)
    p99, worst = pedestrian_overlap(tracks)
    assert p99 <= 0.05 and worst <= 0.10, (p99, worst)
    assert math.isfinite(p99)
