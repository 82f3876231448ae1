"""The family registry: :class:`Param` (one knob and its sampling range), :class:`Family` (a
layout builder with its knobs), the behaviour knobs every family shares, and :func:`sample_scene`.

The families register themselves with :func:`family` when their modules are imported
(:mod:`scenes.procedural` imports them all, in a fixed order: that order is ``FAMILIES``'s).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable
from urllib.parse import urlencode

import numpy as np

from scenes.procedural.tables import _DENSITY_HIGH, _r
from testbed.scene import Scene, SceneError, parse_scene

__all__ = ["Param", "Family", "FAMILIES", "BEHAVIOUR_PARAMS", "family", "sample_scene"]


@dataclass(frozen=True)
class Param:
    """One parameter of a family: its default, the range :func:`sample_scene` draws it from
    (``low``..``high``, uniform; integers inclusive) and the wider range ``limits`` accepted when it
    is given explicitly (default: the sampling range). ``choices`` (strings) makes it categorical;
    categorical parameters are not drawn (``sample_scene`` uses the default unless told)."""

    default: Any
    low: float | None = None
    high: float | None = None
    doc: str = ""
    integer: bool = False
    limits: tuple[float, float] | None = None
    choices: tuple[str, ...] = ()
    draw_choice: bool = False
    """Categorical parameters are drawn uniformly among ``choices`` when this is set."""

    def sample(self, rng: np.random.Generator) -> Any:
        if self.choices:
            return self.choices[int(rng.integers(len(self.choices)))] if self.draw_choice else self.default
        if self.integer:
            return int(rng.integers(int(self.low), int(self.high) + 1))
        return round(float(rng.uniform(self.low, self.high)), 3)

    def check(self, family: str, name: str, value: Any) -> Any:
        """``value`` converted to the parameter's type; SceneError when it does not fit."""
        where = f"procedural:{family}"
        if self.choices:
            if value not in self.choices:
                raise SceneError(where, name, f"must be one of {', '.join(self.choices)}, got {value!r}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SceneError(where, name, f"expected a finite number, got {value!r}")
        if self.integer:
            if int(value) != value:
                raise SceneError(where, name, f"expected an integer, got {value!r}")
            value = int(value)
        else:
            value = float(value)
        lo, hi = self.limits or (self.low, self.high)
        if not lo <= value <= hi:
            raise SceneError(where, name, f"must lie in [{lo:g}, {hi:g}], got {value:g}")
        return value


_DENSITY = Param(1.0, 0.5, _DENSITY_HIGH, "multiplier of all arrival rates", limits=(0.0, 5.0))

BEHAVIOUR_PARAMS: dict[str, Param] = {
    "speed_mean": Param(1.34, 0.85, 1.65, "mean preferred speed [m/s]", limits=(0.5, 2.0)),
    "speed_std": Param(0.26, 0.1, 0.3, "spread of preferred speeds [m/s]", limits=(0.0, 0.6)),
    "speed_contrast": Param(0.0, 0.0, 0.3, "flows alternately this much faster / slower (commuters, "
                            "visitors): speed_scale 1 +- contrast", limits=(0.0, 0.6)),
    "group_share": Param(0.1, 0.0, 0.4, "share of arrivals that are groups", limits=(0.0, 1.0)),
    "group_formation": Param("cluster", doc="how groups walk", choices=("cluster", "abreast", "file"),
                             draw_choice=True),
    "group_cohesion": Param(1.0, 0.5, 2.0, "multiplier of the group cohesion gain", limits=(0.0, 5.0)),
    "linger_share": Param(0.0, 0.0, 0.25, "share of arrivals that stop once on their way"),
    "linger_time_mean": Param(20.0, 5.0, 40.0, "mean linger stop [s]", limits=(1.0, 600.0)),
    "wander_radius": Param(0.0, 0.0, 1.0, "standing people drift within this radius [m]", limits=(0.0, 3.0)),
    "hesitation_rate": Param(0.0, 0.0, 0.04, "brief stop-and-go pauses per second of walking [1/s]",
                             limits=(0.0, 0.2)),
    "side_preference": Param(1.0, -1.0, 1.0, "+1 keep right, -1 keep left, 0 mixed"),
    "wall_preference": Param(0.0, -0.6, 0.8, "> 0 walk along walls, < 0 keep to the centre",
                             limits=(-1.0, 1.0)),
    "corner_cutting": Param(0.0, 0.0, 1.0, "0 routes keep off walls, 1 desire lines cut corners"),
}
"""How people behave, shared by every family (see :class:`testbed.scene.Behaviour`); the defaults
are the simulator's original behaviour. :func:`sample_scene` draws them from a generator of their
own (seeded by the scene's seed), so a family's layout for a seed does not depend on them. A family
may give other defaults or ranges for some of them (its ``behaviour`` overrides)."""

_BEHAVIOUR_TABLE = ("group_formation", "group_cohesion", "linger_share", "linger_time_mean", "wander_radius",
                    "hesitation_rate", "side_preference", "wall_preference", "corner_cutting")
"""Behaviour parameters that go into the scene's ``[behaviour]`` table as they are."""


def _apply_behaviour(data: dict, values: dict) -> None:
    """Write the behaviour parameters in ``values`` into the TOML-shaped scene ``data``."""
    behaviour = {k: values[k] for k in _BEHAVIOUR_TABLE}
    behaviour["linger_time_std"] = _r(values["linger_time_mean"] / 2)
    data["behaviour"] = {**behaviour, **data.get("behaviour", {})}
    ped = data.setdefault("pedestrians", {})
    ped.setdefault("speed_mean", values["speed_mean"])
    ped.setdefault("speed_std", values["speed_std"])
    ped.setdefault("speed_min", min(0.5, values["speed_mean"]))
    for k, flow in enumerate(data.get("flows", [])):
        flow.setdefault("group_share", values["group_share"])
        if values["speed_contrast"] > 0:
            flow.setdefault("speed_scale", _r(1.0 + values["speed_contrast"] * (1 if k % 2 == 0 else -1)))


@dataclass(frozen=True)
class Family:
    """A layout family: ``family(rng_or_seed, **params) -> Scene``; ``params`` documents each knob."""

    name: str
    build: Callable[..., dict]
    params: dict[str, Param] = field(default_factory=dict)
    doc: str = ""
    behaviour: dict[str, Param] = field(default_factory=dict)
    """The behaviour parameters (:data:`BEHAVIOUR_PARAMS` with this family's overrides)."""

    @property
    def all_params(self) -> dict[str, Param]:
        """Layout then behaviour parameters."""
        return {**self.params, **self.behaviour}

    def __call__(self, rng_or_seed: np.random.Generator | int = 0, **params) -> Scene:
        """The scene with ``params`` (defaults for the rest). With an integer seed it equals
        ``sample_scene(name, seed, **all_values)``, so its ``source`` spec rebuilds it; with a
        Generator the layout draws come from it and ``source`` carries no seed."""
        values = self.resolve(params)
        if isinstance(rng_or_seed, np.random.Generator):
            return self._make(rng_or_seed, values, None)
        return sample_scene(self.name, rng_or_seed, **values)

    def resolve(self, params: dict) -> dict:
        """Defaults filled in and every value checked; unknown names raise SceneError."""
        known = self.all_params
        for name in params:
            if name not in known:
                raise SceneError(
                    f"procedural:{self.name}", name,
                    f"unknown parameter; valid: {', '.join(known)}",
                )
        return {n: p.check(self.name, n, params.get(n, p.default)) for n, p in known.items()}

    def _make(self, rng: np.random.Generator, values: dict, seed: int | None) -> Scene:
        spec = f"procedural:{self.name}?" + urlencode({**values, **({} if seed is None else {"seed": seed})})
        data = self.build(rng, **{n: values[n] for n in self.params})
        _apply_behaviour(data, values)
        data.setdefault("name", f"{self.name}" + ("" if seed is None else f"_{seed}"))
        data.setdefault("description", f"procedural {self.name}: " + ", ".join(f"{k}={values[k]}" for k in self.params))
        return parse_scene(data, source=spec)


FAMILIES: dict[str, Family] = {}
"""Family name -> :class:`Family`."""


def family(params: dict[str, Param], behaviour: dict[str, Param] | None = None):
    def register(build: Callable[..., dict]) -> Family:
        fam = Family(build.__name__, build, {**params, "density": _DENSITY}, (build.__doc__ or "").strip(),
                     {**BEHAVIOUR_PARAMS, **(behaviour or {})})
        FAMILIES[fam.name] = fam
        return fam

    return register


def sample_scene(family: str, seed: int, **overrides) -> Scene:
    """A scene of ``family`` with every parameter not in ``overrides`` drawn from its range.

    One ``np.random.default_rng(seed)`` draws the layout parameters (in the family's parameter
    order) and then the layout; a second generator, ``default_rng([seed, 1, crc32(family)])``, draws the behaviour
    parameters. So ``(family, seed, overrides)`` names exactly one scene, and the layout of a seed
    is the same whatever its behaviour.
    """
    if family not in FAMILIES:
        raise SceneError("procedural", "family", f"unknown family {family!r}; known: {', '.join(FAMILIES)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SceneError(f"procedural:{family}", "seed", f"expected an integer >= 0, got {seed!r}")
    fam = FAMILIES[family]
    fam.resolve(overrides)  # reject unknown names before drawing
    rng = np.random.default_rng(seed)
    drawn = {name: p.sample(rng) for name, p in fam.params.items()}  # always draw all: stable streams
    rng_behaviour = np.random.default_rng([seed, 1, zlib.crc32(family.encode())])
    drawn.update({name: p.sample(rng_behaviour) for name, p in fam.behaviour.items()})
    values = fam.resolve({**drawn, **overrides})
    return fam._make(rng, values, seed)
