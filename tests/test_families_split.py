"""The place families, the family-level split, eval-adapt's scene list and realism's spread."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scenes.procedural import BEHAVIOUR_PARAMS, FAMILIES, sample_scene
from scenes.splits import (HELD_OUT_FAMILIES, HELD_OUT_SEED_BASE, TRAINING_FAMILIES, held_out_layouts,
                           training_layouts, unseen_family_layouts)
from testbed.errors import UserError
from testbed.experiments.adaptation import (GROUP_FAMILIES, GROUP_GIVEN, GROUP_SEEDS, AdaptationConfig,
                                            evaluation_scenes)
from testbed.experiments.motion_stats import MotionStats
from testbed.experiments.realism import BUILT_IN, RealismResult, SceneRealism, obstacle_penetration, spread
from testbed.sim.simulator import Simulator

PLACES = ("sidewalk", "forecourt", "plaza_groups", "transit_stop", "gate_line")


def test_nine_or_more_families_and_a_family_split():
    assert len(FAMILIES) >= 9 and set(PLACES) <= set(FAMILIES)
    assert len(HELD_OUT_FAMILIES) >= 2
    assert set(HELD_OUT_FAMILIES).isdisjoint(TRAINING_FAMILIES)
    assert set(HELD_OUT_FAMILIES) | set(TRAINING_FAMILIES) == set(FAMILIES)
    assert {f for f, _ in training_layouts(50)} == set(TRAINING_FAMILIES)
    assert {f for f, _ in held_out_layouts(40)} == set(TRAINING_FAMILIES)
    assert {f for f, _ in unseen_family_layouts(6)} == set(HELD_OUT_FAMILIES)
    assert all(s >= HELD_OUT_SEED_BASE for _, s in held_out_layouts(8) + unseen_family_layouts(4))


def test_generate_defaults_to_the_training_families():
    from testbed.pipeline.generate import GenerateConfig

    assert GenerateConfig(scenes=3).families == TRAINING_FAMILIES
    assert GenerateConfig(scenes=3, families=("gate_line",)).families == ("gate_line",)  # only when named


def test_behaviour_is_drawn_apart_from_the_layout():
    """The layout of a seed does not depend on its behaviour, and behaviour can be fixed in a spec."""
    for family in FAMILIES:
        a = sample_scene(family, 11)
        b = sample_scene(family, 11, linger_share=0.2, side_preference=-1.0)
        assert a.obstacles == b.obstacles and a.regions == b.regions
        assert b.behaviour.linger_share == 0.2 and b.behaviour.side_preference == -1.0
    drawn = [sample_scene("corridor", s).behaviour for s in range(20)]
    assert len({d.side_preference for d in drawn}) > 10  # sampled, not fixed
    assert {d.group_formation for d in drawn} == {"cluster", "abreast", "file"}
    for p in BEHAVIOUR_PARAMS.values():
        assert p.doc


@pytest.mark.parametrize("family", PLACES)
def test_place_families_run_without_walls_crossed(family):
    for seed in range(2):
        scene = sample_scene(family, seed)
        sim = Simulator(scene, seed=seed)
        tracks = sim.run(90.0)
        assert sim.spawned > 10 and sim.arrived > 0, (family, seed)
        assert obstacle_penetration(scene, tracks) < 0.02


def test_transit_stop_boards_in_bursts():
    scene = sample_scene("transit_stop", 3, headway=60.0, boarding_share=0.6, density=1.5)
    att = scene.attractors[0]
    sim = Simulator(scene, seed=0)
    leave = []
    before = {}
    for _ in range(450):
        sim.step()
        now = dict(zip(sim.agents.ids, sim.agents.standing))
        leave += [sim.time for i, s in before.items() if s and not now.get(i, True)]
        before = now
    assert len(leave) > 5
    phase = (np.array(leave) - att.release_offset) % att.release_period
    assert np.all(np.minimum(phase, att.release_period - phase) < 0.41)


def test_evaluation_scenes_groups():
    cfg = AdaptationConfig(layouts=4, family_layouts=2)
    default = evaluation_scenes(None, cfg)
    assert [e.group for e in default] == [GROUP_SEEDS] * 4 + [GROUP_FAMILIES] * 2
    assert {e.family for e in default[4:]} == set(HELD_OUT_FAMILIES)
    given = evaluation_scenes(["gate_line", "corridor", "t_junction", "procedural:sidewalk?seed=3"], cfg)
    assert [e.group for e in given] == [GROUP_FAMILIES] * 2 + [GROUP_SEEDS] * 2 + [GROUP_GIVEN] * 2
    assert given[-1].family == "sidewalk" and given[-2].family == ""
    with pytest.raises(UserError):
        evaluation_scenes(["no_such_scene"], cfg)
    with pytest.raises(UserError, match="more than once"):
        evaluation_scenes(["t_junction", "t_junction"], cfg)


def fake(name, group, speed, still):
    stats = MotionStats(10, 100, speed, speed, 0.0, 2.0, still * 2, 5.0, 0.2, 1.0, 5.0, still)
    return SceneRealism(name, stats, 10, 10, 1.0, 5, 0.0, 0.0, 0.0, group)


def test_spread_reports_ranges_per_group_and_the_target():
    real = {"eth": fake("e", "", 1.3, 0.03).stats}
    scenes = [fake("b", BUILT_IN, 1.0, 0.04), fake("c0", "corridor", 0.75, 0.22), fake("c1", "corridor", 1.35, 0.04)]
    res = RealismResult(scenes, real, 60.0, 10.0, 0, None)
    sp = spread(res)
    assert sp["corridor"]["speed_mean"] == [0.75, 1.35] and sp["sampled"]["scenes"] == 2
    assert sp["sampled"]["covers"] == {"speed_mean": True, "still_share": True}
    assert sp[BUILT_IN]["scenes"] == 1 and sp["real"]["scenes"] == 1
    narrow = RealismResult(scenes[:2], real, 60.0, 10.0, 0, None)
    assert spread(narrow)["sampled"]["covers"]["speed_mean"] is False
    assert math.isnan(spread(RealismResult([], real, 60, 10, 0, None))["real"]["speed_mean"][0]) is False
