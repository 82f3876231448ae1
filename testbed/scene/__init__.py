"""Scenes: the data model, the TOML scene format and the checks every scene passes.

- :mod:`testbed.scene.model`: the frozen dataclasses (bounds, obstacles, regions, flows,
  attractors, pedestrians, behaviour, simulator settings), in metres and seconds;
- :mod:`testbed.scene.toml_format`: the file format (reference in its docstring), its reader
  :func:`load_scene` / :func:`parse_scene` and its writer :func:`scene_to_dict`;
- :mod:`testbed.scene.validation`: :func:`validate_scene` and the size limits.

Errors are :class:`SceneError` and read ``FILE: FIELD: REASON``.
"""

from testbed.scene.model import (
    BEHAVIOUR_LIMITS,
    GROUP_FORMATIONS,
    Attractor,
    Behaviour,
    Bounds,
    Circle,
    DomainShift,
    Flow,
    Obstacle,
    PedestrianParams,
    Polygon,
    Rectangle,
    Region,
    Scene,
    SceneError,
    PopulationLimits,
    Wall,
)
from testbed.scene.toml_format import load_scene, parse_scene, scene_to_dict
from testbed.scene.validation import validate_scene

__all__ = [
    "Bounds", "Polygon", "Rectangle", "Circle", "Wall", "Obstacle", "Region", "Flow", "Attractor",
    "PedestrianParams", "DomainShift", "Behaviour", "BEHAVIOUR_LIMITS", "GROUP_FORMATIONS", "PopulationLimits",
    "Scene", "SceneError", "load_scene", "parse_scene", "scene_to_dict", "validate_scene",
]
