"""Trajectory data: track containers, windows for prediction, and file formats."""

from testbed.data.tracks import Tracks

__all__ = ["Tracks"]
