"""Experiments: the evaluation sweeps (navigation, prediction, adaptation), benchmarks, calibration.

The sweeps fan their independent jobs out through :func:`testbed.parallel.run_jobs`; job functions
that use torch pin it to one thread with :func:`testbed.parallel.torch_threads`.
"""
