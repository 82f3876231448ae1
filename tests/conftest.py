"""Fixtures shared by several test files (a file's own fixture of the same name takes precedence)."""

from __future__ import annotations

import pytest
import torch

from testbed.predict.trajicl import TrajICL, preset
from trajicl_synthetic import synthetic_windows


@pytest.fixture(scope="module")
def model():
    """A seeded tiny-preset TrajICL in eval mode."""
    torch.manual_seed(0)
    return TrajICL(preset("tiny")).eval()


@pytest.fixture(scope="module")
def windows():
    """Synthetic windows of 2 scenes (seed 5)."""
    return synthetic_windows(seed=5, n_scenes=2)[1]
