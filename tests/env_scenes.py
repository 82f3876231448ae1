"""Tiny scene files for the environment tests (written into a pytest tmp_path)."""

from __future__ import annotations

from pathlib import Path

import tomli_w

EMPTY_ROOM = {
    "name": "env_test_room",
    "bounds": {"xmin": 0.0, "ymin": 0.0, "xmax": 10.0, "ymax": 8.0},
    "obstacles": [{"type": "circle", "center": [5.0, 4.0], "radius": 0.5},
                  {"type": "rectangle", "center": [8.0, 6.5], "size": [0.2, 3.0]}],
    "sim": {"max_population": 1, "initial_population": 0},
}
"""A 10 x 8 m room with a pillar at (5, 4) r 0.5 and a thin wall x = 7.9..8.1, y = 5..8; nobody walks."""

CORRIDOR = {
    "name": "env_test_corridor",
    "bounds": {"xmin": 0.0, "ymin": 0.0, "xmax": 14.0, "ymax": 4.0},
    "obstacles": [{"type": "rectangle", "center": [9.0, 3.8], "size": [1.0, 0.4]}],
    "regions": {"west": {"type": "rectangle", "center": [0.8, 2.0], "size": [1.2, 3.6]},
                "east": {"type": "rectangle", "center": [13.2, 2.0], "size": [1.2, 3.6]}},
    "flows": [{"name": "eastbound", "source": "west", "sink": "east", "rate": 0.8},
              {"name": "westbound", "source": "east", "sink": "west", "rate": 0.5}],
    "sim": {"max_population": 30, "initial_population": 8},
}
"""A 14 x 4 m corridor walked both ways."""


def write_scene(tmp_path: Path, data: dict) -> str:
    path = Path(tmp_path) / f"{data['name']}.toml"
    path.write_bytes(tomli_w.dumps(data).encode())
    return str(path)

GALLERY = {**CORRIDOR, "name": "env_test_gallery",
           "bounds": {"xmin": 0.0, "ymin": 0.0, "xmax": 14.0, "ymax": 7.0}}
"""The corridor's flows in a 14 x 7 m hall: a robot near (7, 6.5) watches people pass below it."""
GALLERY_SEAT = {"start": [7.0, 6.5], "goal": [7.6, 6.5]}
