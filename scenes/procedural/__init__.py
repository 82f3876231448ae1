"""Procedural layout families: parameters and a seed in, a validated :class:`~testbed.scene.Scene` out.

Each family is a :class:`Family` (callable as ``family(rng_or_seed, **params) -> Scene``) in the
registry :data:`FAMILIES`. Parameters left out take their default; :func:`sample_scene` instead draws
every parameter not given from its documented range (uniform; integers inclusive), then builds the
layout with the same generator, so one seed names one scene::

    from scenes.procedural import FAMILIES, sample_scene
    scene = sample_scene("corridor", seed=3, width=4.0)     # other parameters drawn from ranges
    scene = FAMILIES["bottleneck"](7, door_width=1.2)       # other parameters at their defaults

Every family takes ``density`` (default 1.0, sampled in [0.5, 1.5]), a multiplier of all arrival
rates; at 1.0 the rates are moderate (the crowd reaches its goals). Every scene is built as a
TOML-shaped dict and passed through :func:`testbed.scene.parse_scene`, so it satisfies the same
checks as a scene file; layouts are constructed so that they always do (obstacles kept apart by at
least :data:`MIN_GAP`, regions kept clear). ``Scene.source`` holds the spec that rebuilds the scene,
e.g. ``procedural:corridor?length=30&width=4&...&seed=3`` (see :func:`scenes.resolve_scene`).

Families and their randomised quantities (ranges are those of :func:`sample_scene`):

corridor
    A straight corridor, walked both ways; optional boxes against the side walls and a notice board
    where some people stop. length [m] 15-50, width [m] 2.5-8, bidirectional_share (fraction of
    arrivals walking westbound) 0-0.5, side_obstacles (count) 0-6, stop_probability 0-0.1.
    Total arrival rate 0.12 ped/(m s) x width x density.
    Side boxes: length U(0.5, 2) m, depth U(0.1, 0.2) x width, x positions uniform, not overlapping.
bottleneck
    A room emptying through ``door_count`` doors in its east wall into a 6 m deep hall.
    room_width [m] 8-20, room_depth [m] 6-15, door_width [m] 0.8-1.6, door_count 1-3,
    initial_density (people in the room at t=0) [ped/m^2] 0-1. Doors are evenly spaced.
    Arrival rate: 0.5 x density x 1.5 ped/(m s) x total door width.
obstacle_field
    A yard with obstacles placed uniformly at random, at least MIN_GAP apart and clear of the
    entrance strips, crossed east-west and north-south. width [m] 20-40, height [m] 15-30,
    obstacle_count 5-40, size_min [m] 0.4-1.0, size_max [m] 1.0-3.0, shapes "mixed" | "circle" |
    "rectangle" | "polygon" (sampled: "mixed"), stop_probability 0-0.1. Shapes: circles of diameter s,
    rectangles s x U(0.3, 1) s at a uniform angle, star-shaped polygons of 3-7 vertices at radii
    U(0.6, 1) s/2; s ~ U(size_min, size_max). Fewer obstacles are placed when no room is left
    (the description says how many). Total arrival rate 0.02 ped/(m s) x (width + height) x density.
crossing
    A square plaza crossed by ``flow_count`` flows whose axes are spread evenly over 180 degrees
    (uniform jitter of a quarter step; each walked either way, sink direction jittered by up to
    0.4 rad), with an optional square grid of round pillars and a kiosk.
    size [m] 15-40, flow_count 2-6, pillar_grid (pillars per side, 0 = none) 0-5, pillar_radius [m]
    0.2-0.6, stop_probability 0-0.15. Fewer pillars per side when they would stand closer than
    MIN_GAP; none within 1.5 m of an entrance. Total arrival rate 0.048 ped/(m s) x size x density.
junction
    Corridors of width ``arm_width`` meeting at a square: 3 arms (a T, the missing arm drawn at
    random) or 4 (a crossroads); flows between every pair of arms, ``turn_share`` of the arrivals
    turning. arms 3-4, arm_width [m] 2.5-8, arm_length [m] 8-20, turn_share 0-1.
    Arrivals per arm 0.05 ped/(m s) x arm_width x density.

sidewalk
    A sidewalk along a facade with ``shops`` entrances: people walk by both ways; ``shop_share`` of
    the arrivals walk into or out of a shop (a door region on the facade, a source or a sink);
    passers-by stop at shop windows between the doors with ``window_probability``; benches, bins and
    trees along the curb. length [m] 25-60, width [m] 3-7, shops 2-6, shop_share 0.1-0.4,
    window_probability 0.05-0.3, furniture (count) 0-6. Total arrival rate 0.1 ped/(m s) x width x
    density. Behaviour: wall_preference sampled in [-0.2, 0.8] (facade walkers), speed_contrast in
    [0, 0.3] (walkers and shoppers differ).
forecourt
    A building forecourt: a crowd streams out of the entrance in bursts (``burst_share`` of every
    ``burst_period``, a lecture or show ending) towards the south, west and east edges, while others
    walk in steadily; facade walls beside the door, planters on the forecourt. width [m] 18-40,
    depth [m] 12-25, door_width [m] 2-6, burst_period [s] 60-180, burst_share 0.2-0.8, planters 0-6.
    Mean rate 0.1 ped/(m s) x door width x density out, 0.6 of that in.
plaza_groups
    A busy square where groups stand and talk at ``clusters`` spots (attractors with long dwells)
    while ``through_flows`` flows cut across; sometimes a fountain. size [m] 15-35, clusters 3-8,
    talk_probability 0.15-0.5, talk_time [s] 30-120, through_flows 2-4. Total arrival rate
    0.06 ped/(m s) x size x density. Behaviour: group_share sampled in [0.25, 0.6].
transit_stop
    A tram or bus stop on a sidewalk: passers-by walk along; ``boarding_share`` of the arrivals wait
    on the platform (an attractor released every ``headway``: they board together through the
    doors region at the curb) while alighting passengers stream from the doors for 12 s after each
    arrival (a scheduled flow). length [m] 25-50, width [m] 4-8, headway [s] 60-240, boarding_share
    0.2-0.6, platform_length [m] 8-18, shelter 0-1. Total arrival rate 0.1 ped/(m s) x width x density.
gate_line
    A line of ``gates`` ticket gates across a hall: people walk through one gate each (a waypoint),
    stand ``check_time`` in it (an attractor) and walk on, queueing behind it when busy;
    ``exit_gates`` serve the other direction. width [m] 12-30, depth [m] 12-22, gates 3-8,
    gate_width [m] 0.7-1.0, check_time [s] 1-4, exit_gates 1-3. Arrivals per entry gate
    0.5 / (check_time + 1.5) ped/s x density (about a third of its capacity), half that per exit gate.

Behaviour, shared by every family (:data:`BEHAVIOUR_PARAMS`, drawn by :func:`sample_scene` from a
generator of their own; the defaults are the simulator's original behaviour, the ranges follow):
speed_mean [m/s] 0.85-1.65 and speed_std 0.1-0.3 of the preferred speed; speed_contrast 0-0.3 (flows
alternately faster and slower); group_share 0-0.4 and group_formation (cluster, abreast or file),
group_cohesion 0.5-2; linger_share 0-0.25 with linger_time_mean [s] 5-40; wander_radius [m] 0-1;
hesitation_rate [1/s] 0-0.04; side_preference -1 (keep left) to +1 (keep right); wall_preference
-0.6 to 0.8; corner_cutting 0-1 (see :class:`testbed.scene.Behaviour`). Families override some
ranges (noted above). Any of them can be fixed in a spec, e.g. ``procedural:corridor?linger_share=0.2``.

Attractor regions (notice board, spot, kiosk, windows, talk spots, platform) are sized from Little's law so that the people expected
to stand there average at most 0.5 ped/m^2 at density 1.5; the layout does not depend on density.
"""

from scenes.procedural.family import BEHAVIOUR_PARAMS, FAMILIES, Family, Param, sample_scene
from scenes.procedural.tables import MIN_GAP
from scenes.procedural.walkways import bottleneck, corridor, crossing, junction, obstacle_field  # registers them
from scenes.procedural.places import forecourt, gate_line, plaza_groups, sidewalk, transit_stop  # after those

__all__ = [
    "MIN_GAP", "Param", "Family", "FAMILIES", "sample_scene", "BEHAVIOUR_PARAMS",
    "corridor", "bottleneck", "obstacle_field", "crossing", "junction",
    "sidewalk", "forecourt", "plaza_groups", "transit_stop", "gate_line",
]
