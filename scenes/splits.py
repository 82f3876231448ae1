"""Which procedural layouts train the predictor and which are held out for evaluation.

Two kinds of held-out layouts, so that a stress test can tell interpolation from adaptation:

- **unseen seeds**: new seeds of the training families. A layout is named by ``(family, seed)``
  (see :func:`scenes.procedural.sample_scene`); training draws seeds below
  :data:`HELD_OUT_SEED_BASE`, held-out layouts use seeds from it upwards, so no held-out layout is
  ever generated for training, whatever the number of training scenes.
- **unseen families**: :data:`HELD_OUT_FAMILIES`, kinds of places (with their behaviours) that no
  shipped checkpoint is trained on. Training layouts and ``testbed generate`` by default draw from
  :data:`TRAINING_FAMILIES` only.
"""

from __future__ import annotations

from scenes.procedural import FAMILIES

__all__ = ["HELD_OUT_SEED_BASE", "HELD_OUT_FAMILIES", "TRAINING_FAMILIES", "held_out_layouts",
           "unseen_family_layouts", "training_layouts"]

HELD_OUT_SEED_BASE = 1_000_000
"""Seeds >= this are reserved for held-out layouts."""

HELD_OUT_FAMILIES: tuple[str, ...] = ("gate_line", "transit_stop")
"""Families no shipped checkpoint is trained on: queues at ticket gates, and waiting crowds that
board and alight in bursts (behaviours absent from the training families)."""

TRAINING_FAMILIES: tuple[str, ...] = tuple(sorted(f for f in FAMILIES if f not in HELD_OUT_FAMILIES))
"""Every other family, sorted."""


def held_out_layouts(n: int = 24) -> list[tuple[str, int]]:
    """Unseen seeds of the training families: families in turn, seeds ``HELD_OUT_SEED_BASE + i``."""
    families = TRAINING_FAMILIES
    return [(families[i % len(families)], HELD_OUT_SEED_BASE + i) for i in range(n)]


def unseen_family_layouts(n: int = 8) -> list[tuple[str, int]]:
    """Layouts of the held-out families: families in turn, seeds ``HELD_OUT_SEED_BASE + i``."""
    families = HELD_OUT_FAMILIES
    return [(families[i % len(families)], HELD_OUT_SEED_BASE + i) for i in range(n)]


def training_layouts(n: int, offset: int = 0) -> list[tuple[str, int]]:
    """``n`` training layouts: training families in turn, seeds ``offset + i`` (below the held-out base)."""
    if offset < 0 or offset + n > HELD_OUT_SEED_BASE:
        raise ValueError(f"training seeds must lie in [0, {HELD_OUT_SEED_BASE}), got offset={offset}, n={n}")
    families = TRAINING_FAMILIES
    return [(families[i % len(families)], offset + i) for i in range(n)]
