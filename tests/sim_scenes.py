"""Tiny scenes built in code for the simulator tests."""

from __future__ import annotations

from testbed.scene import (Bounds, Circle, Flow, Region, Rectangle, Scene, PopulationLimits, Wall)

DOOR_Y = (4.5, 5.5)
"""The door's span in y [m] in :func:`door_scene` (wall at x = 10)."""


def door_scene(rate: float = 1.0, cap: int = 200, initial: int = 0, back_rate: float = 0.0) -> Scene:
    """20 x 10 m room cut by a wall at x = 10 with a 1 m door at y in [4.5, 5.5], a pillar at (5, 5).

    Flow "w2e" goes from the west strip to the east strip (``rate`` [1/s]), "e2w" back.
    """
    obstacles = (
        Wall((10, 0), (10, DOOR_Y[0] - 0.1), 0.2),  # square caps add 0.1 m
        Wall((10, DOOR_Y[1] + 0.1), (10, 10), 0.2),
        Circle((5, 5), 0.6),
    )
    regions = (
        Region("west", Rectangle((1, 5), (1.5, 8))),
        Region("east", Rectangle((19, 5), (1.5, 8))),
    )
    flows = [Flow("w2e", "west", "east", rate)]
    if back_rate > 0:
        flows.append(Flow("e2w", "east", "west", back_rate, group_share=0.3))
    return Scene("door", Bounds(0, 0, 20, 10), obstacles, regions, tuple(flows),
                 sim=PopulationLimits(max_population=cap, initial_population=initial))


def open_corridor(rate: float = 0.5, cap: int = 50, source_height: float = 0.4) -> Scene:
    """20 x 6 m empty room; flow "w2e" from a thin strip at x = 1 (y = 3) to the east edge."""
    regions = (
        Region("west", Rectangle((1, 3), (1.0, source_height))),
        Region("east", Rectangle((19.5, 3), (1.0, 6))),
    )
    return Scene("corridor", Bounds(0, 0, 20, 6), (), regions, (Flow("w2e", "west", "east", rate),),
                 sim=PopulationLimits(max_population=cap))
