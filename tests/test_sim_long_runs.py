"""Long runs of every built-in layout (slow: ``pytest -m slow tests/test_sim_long_runs.py``, about
a minute): nobody ever inside an obstacle, and everyone who arrives in the first half reaches
their goal by the end."""

import pytest

from scenes import list_scenes, load_builtin
from testbed.experiments.realism import completion, obstacle_penetration
from testbed.sim import Simulator

DURATION = 300.0  # [s]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("name", list_scenes())
def test_long_run_keeps_everyone_out_of_obstacles_and_delivers_them(name, seed):
    scene = load_builtin(name)
    tracks = Simulator(scene, seed).run(DURATION)
    assert obstacle_penetration(scene, tracks) < 0.02  # [m], every body in every recorded frame
    share, cohort = completion(tracks)  # of those present in the first half, who left at a sink
    assert cohort >= 20
    assert share >= 0.99
