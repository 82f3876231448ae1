"""The one settings loader: unknown keys, nested tables, invalid values, one error type."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.config import ConfigError, config_from_mapping
from testbed.env.crowd_nav import CrowdNavConfig
from testbed.errors import UserError
from testbed.sim import SimConfig


def test_unknown_key_names_the_source_and_the_known_ones():
    with pytest.raises(ConfigError, match=r"run.toml \[sim\]\.physics: unknown setting 'dtt'; known: .*friction"):
        config_from_mapping(SimConfig, {"physics": {"dtt": 0.1}}, "run.toml [sim]", what="setting")
    with pytest.raises(ValueError, match="CrowdNavEnv: unknown argument 'speed'"):  # also a ValueError
        CrowdNavConfig.from_overrides(speed=2.0)


def test_a_nested_table_sets_only_its_keys_on_the_current_value():
    base = CrowdNavConfig.from_overrides(reward={"success": 2.0})
    cfg = CrowdNavConfig.from_overrides(base, reward={"collision": -1.0}, density=1.5)
    assert cfg.reward.success == 2.0 and cfg.reward.collision == -1.0 and cfg.task.density == 1.5
    assert cfg.observation == CrowdNavConfig().observation


def test_flat_arguments_set_one_field_of_their_group():
    cfg = CrowdNavConfig.from_overrides(v_max=1.5, robot_radius=0.4, n_max=8, scene="corridor_bidirectional",
                                        robot={"goal_radius": 0.5})
    assert (cfg.robot.v_max, cfg.robot.radius, cfg.robot.goal_radius) == (1.5, 0.4, 0.5)
    assert cfg.observation.n_max == 8 and cfg.task.scene == "corridor_bidirectional"
    with pytest.raises(ConfigError, match="v_max given twice"):
        CrowdNavConfig.from_overrides(v_max=1.5, robot={"v_max": 2.0})


def test_a_rejected_value_is_one_config_error_naming_the_source():
    with pytest.raises(ConfigError, match="CrowdNavEnv.robot: RobotConfig.v_max"):
        CrowdNavConfig.from_overrides(v_max=-1.0)
    with pytest.raises(UserError, match="expected a table of settings, got list"):
        config_from_mapping(SimConfig, [1, 2], "x.toml", what="setting")


_PHYSICS = [f.name for f in dataclasses.fields(SimConfig().physics)]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from(_PHYSICS), unique=True))
def test_setting_fields_to_their_defaults_gives_the_default(names):
    default = SimConfig()
    table = {"physics": {n: getattr(default.physics, n) for n in names}}
    assert SimConfig.from_dict(table) == default


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.text(min_size=1, max_size=8), st.integers(), max_size=4))
def test_random_keys_load_or_fail_with_a_config_error(table):
    try:
        config_from_mapping(SimConfig, table, "fuzz", what="setting")
    except ConfigError as err:
        assert str(err).startswith("fuzz")
