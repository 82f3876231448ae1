"""One way to build a settings dataclass from a mapping (a TOML table, keyword overrides, a JSON
header), with one error type.

``config_from_mapping(SimConfig, {"physics": {"dt": 0.05}}, "run.toml [sim]")`` checks every key
against the dataclass's fields (an unknown one is an error listing the known ones), builds nested
settings dataclasses from nested tables (starting from the field's current value, so a table sets
only the keys it names), and reports what the dataclass rejects as a :class:`ConfigError` that
names the source and the field. The simulator, the env and the TrajICL configs all load this way.

Naming: a ``...Config`` says how a component runs (``SimConfig``, ``CrowdNavConfig``,
``TrainConfig``, ``ViewerConfig``); ``...Params`` are the parameters of a model
(``PhysicsParams``, ``SocialForceParams``, ``RoutingParams``, ``PedestrianParams``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from testbed.errors import UserError

__all__ = ["ConfigError", "config_from_mapping"]


class ConfigError(UserError, ValueError):
    """A setting is unknown or invalid; ``str(err)`` names the source and the field."""


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def config_from_mapping(kind: type, data: Mapping[str, Any], source: str, what: str = "field", base: Any = None):
    """``kind(**data)`` (or ``base`` with ``data``'s fields replaced), checked.

    kind: a dataclass. source: where ``data`` came from, for errors (``"run.toml [stage1]"``).
    what: what a key is called in errors (``"argument"``, ``"TrajICL config field"``).
    A value that is a mapping, for a field whose current value is a dataclass, is applied to that
    value recursively (its source gets ``.field``). Raises :class:`ConfigError`.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: expected a table of {what}s, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(kind)}
    unknown = sorted(str(k) for k in data if k not in fields)
    if unknown:
        raise ConfigError(f"{source}: unknown {what} {', '.join(map(repr, unknown))}; known: {', '.join(sorted(fields))}")
    values = {}
    for name, value in data.items():
        current = getattr(base, name) if base is not None else _default(fields[name])
        if isinstance(value, Mapping) and dataclasses.is_dataclass(current) and not isinstance(current, type):
            value = config_from_mapping(type(current), value, f"{source}.{name}", what, base=current)
        values[name] = value
    try:
        return dataclasses.replace(base, **values) if base is not None else kind(**values)
    except (TypeError, ValueError, UserError) as err:
        raise ConfigError(f"{source}: {err}") from None
