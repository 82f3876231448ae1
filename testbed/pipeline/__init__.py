"""From scenes to data: simulate a scene into tracks and prediction windows
(:mod:`testbed.pipeline.simulate`), and generate whole training datasets from the procedural
families, in parallel and resumable (:mod:`testbed.pipeline.generate`).

This layer sits above the simulator and the data formats, which know nothing of it.
"""
