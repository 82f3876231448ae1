"""Imports never depend on the current folder.

``python -m testbed`` and worker processes put the current folder (or the script's) first on
``sys.path``, so a user's ``./scenes/`` or ``./agents/`` folder (where one naturally keeps scene
files) would shadow this project's ``scenes`` and ``agents`` packages. Importing this module puts the
folder that holds ``testbed``, ``scenes`` and ``agents`` first instead; the CLI does so at start,
and the parallel backend in every worker (the fork server imports it before anything else).
"""

from __future__ import annotations

import sys
from pathlib import Path

PACKAGE_ROOT = str(Path(__file__).resolve().parent.parent)
"""The folder holding the testbed, scenes and agents packages."""


def prefer_package_root() -> None:
    """Put :data:`PACKAGE_ROOT` first on ``sys.path`` (once; other entries keep their order)."""
    if sys.path[:1] != [PACKAGE_ROOT]:
        sys.path[:] = [PACKAGE_ROOT] + [p for p in sys.path if p != PACKAGE_ROOT]


prefer_package_root()
