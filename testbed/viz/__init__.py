"""Looking at episodes in the browser: the viser viewer (:mod:`testbed.viz.viewer`), live
streaming of a running episode (:mod:`testbed.viz.live`) and the meshes they draw.

The episode file they read is a data format (:mod:`testbed.data.recording`); report figures are
in :mod:`testbed.experiments.plots`. Nothing here drives the simulator.
"""
