"""Crowd testbed: simulate crowds, predict them in context, navigate a robot among them.

Data flows one way: scene -> sim -> observations -> predictor -> agent -> action.
"""

__version__ = "0.1.0"

OBS_DT = 0.4
"""Observation step [s] (2.5 Hz, the ETH-UCY rate)."""
T_OBS = 9
"""Observed steps per window (the TrajICL setting)."""
T_PRED = 12
"""Predicted steps per window."""
K_MODES = 20
"""Predicted modes per pedestrian."""
