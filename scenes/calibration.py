"""The scenes of the simulator's calibration (``testbed calibrate``), built in code: a
unidirectional corridor with an optional narrowing (the fundamental diagram) and a room emptying
through one door (the specific flow). Their measurements are in :mod:`testbed.experiments.calibrate`."""

from __future__ import annotations

from testbed.scene import Bounds, Flow, PedestrianParams, PopulationLimits, Rectangle, Region, Scene

__all__ = ["corridor_scene", "door_room_scene"]

_WALL = 0.4  # thickness of the narrowing walls [m]


def corridor_scene(inflow: float, exit_width: float | None = None, length: float = 44.0, width: float = 4.0,
                   max_population: int = 500, pedestrians: PedestrianParams | None = None) -> Scene:
    """Unidirectional corridor x in [0, length], y in [0, width] [m], walked west to east.

    inflow: arrival rate [ped/s] at the west end (source 2 m deep); exit_width: width [m] of the
    opening in a wall 4 m before the east end (None or >= width: no narrowing); the sink is the last
    1.6 m. The default measurement area is :func:`corridor_area`.
    """
    if not inflow > 0:
        raise ValueError(f"corridor_scene: inflow must be > 0 [ped/s], got {inflow}")
    obstacles = []
    narrowing = exit_width is not None and exit_width < width
    if narrowing:
        if not exit_width > 0:
            raise ValueError(f"corridor_scene: exit_width must be > 0 [m], got {exit_width}")
        h = (width - exit_width) / 2
        xe = length - 4.0
        obstacles = [Rectangle((xe, h / 2), (_WALL, h)), Rectangle((xe, width - h / 2), (_WALL, h))]
    regions = (
        Region("west", Rectangle((1.2, width / 2), (2.0, width - 0.4))),
        Region("east", Rectangle((length - 1.0, width / 2), (1.6, width - 0.4))),
    )
    tag = f"exit {exit_width:g} m" if narrowing else "open exit"
    return Scene(
        name="calibration_corridor",
        bounds=Bounds(0.0, 0.0, length, width),
        obstacles=tuple(obstacles),
        regions=regions,
        flows=(Flow("eastbound", "west", "east", float(inflow)),),
        pedestrians=pedestrians or PedestrianParams(),
        sim=PopulationLimits(max_population=max_population, initial_population=0),
        description=f"{length:g} x {width:g} m corridor, inflow {inflow:g} ped/s, {tag}",
        source="scenes.calibration.corridor_scene",
    )


def door_room_scene(door_width: float = 1.0, inflow: float = 4.0, room: float = 10.0, hall: float = 6.0,
                    max_population: int = 250, pedestrians: PedestrianParams | None = None) -> Scene:
    """A ``room`` x ``room`` [m] room with one door of ``door_width`` [m] in its east wall (0.2 m thick,
    at x = room) into a ``hall`` [m] deep hall; people arrive at ``inflow`` [ped/s] in the back 6 m
    of the room and leave at the far side of the hall."""
    if not 0 < door_width < room:
        raise ValueError(f"door_room_scene: door_width must lie in (0, {room}) [m], got {door_width}")
    if not inflow > 0:
        raise ValueError(f"door_room_scene: inflow must be > 0 [ped/s], got {inflow}")
    lo, hi = (room - door_width) / 2, (room + door_width) / 2
    walls = (Rectangle((room, lo / 2), (0.2, lo)), Rectangle((room, (hi + room) / 2), (0.2, room - hi)))
    regions = (
        Region("room", Rectangle((3.2, room / 2), (6.0, room - 0.6))),
        Region("exit", Rectangle((room + hall - 0.9, room / 2), (1.5, room - 0.6))),
    )
    return Scene(
        name="calibration_door",
        bounds=Bounds(0.0, 0.0, room + hall, room),
        obstacles=walls,
        regions=regions,
        flows=(Flow("evacuation", "room", "exit", float(inflow)),),
        pedestrians=pedestrians or PedestrianParams(),
        sim=PopulationLimits(max_population=max_population, initial_population=0),
        description=f"{room:g} x {room:g} m room, {door_width:g} m door, inflow {inflow:g} ped/s",
        source="scenes.calibration.door_room_scene",
    )
