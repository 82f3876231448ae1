"""Which procedural layouts train the predictor and which are held out for evaluation.

A layout is named by ``(family, seed)`` (see :func:`scenes.procedural.sample_scene`). Training draws
seeds below :data:`HELD_OUT_SEED_BASE`; the held-out layouts use seeds from it upwards, so no
held-out layout is ever generated for training, whatever the number of training scenes.
"""

from __future__ import annotations

from scenes.procedural import FAMILIES

__all__ = ["HELD_OUT_SEED_BASE", "held_out_layouts", "training_layouts"]

HELD_OUT_SEED_BASE = 1_000_000
"""Seeds >= this are reserved for held-out layouts."""


def held_out_layouts(n: int = 24) -> list[tuple[str, int]]:
    """The fixed held-out layouts: families in turn, seeds ``HELD_OUT_SEED_BASE + i``."""
    families = sorted(FAMILIES)
    return [(families[i % len(families)], HELD_OUT_SEED_BASE + i) for i in range(n)]


def training_layouts(n: int, offset: int = 0) -> list[tuple[str, int]]:
    """``n`` training layouts: families in turn, seeds ``offset + i`` (must stay below the held-out base)."""
    if offset < 0 or offset + n > HELD_OUT_SEED_BASE:
        raise ValueError(f"training seeds must lie in [0, {HELD_OUT_SEED_BASE}), got offset={offset}, n={n}")
    families = sorted(FAMILIES)
    return [(families[i % len(families)], offset + i) for i in range(n)]
