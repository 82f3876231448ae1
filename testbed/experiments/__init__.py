"""Experiments: the evaluation sweeps (navigation, prediction, adaptation), benchmarks, calibration.

The sweeps fan their independent jobs out through :func:`testbed.parallel.run_jobs`; job functions
that use torch pin it to one thread with :func:`testbed.parallel.torch_threads`.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["write_json_record"]


def write_json_record(path: str | Path, record: dict, flag: str = "--json") -> None:
    """Write ``record`` as indented JSON to ``path`` (folders made); an OSError is a UserError naming ``flag``."""
    from testbed.errors import UserError

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record, indent=2) + "\n")
    except OSError as err:
        raise UserError(f"{flag} {path}: cannot write: {err}") from None
