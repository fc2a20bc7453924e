"""Experiments built on the replay; here, prior-sensitivity sweeps (spec, runner, executors, result store).

- :mod:`relocalize.experiments.sweep`: the sweep spec (TOML), its validation and lazy expansion into
  :class:`~relocalize.experiments.sweep.RunTask` objects with stable ids.
- :mod:`relocalize.experiments.runner`: :func:`~relocalize.experiments.runner.run_sweep`, the local
  process-pool executor, the incremental result table and resuming.
- :mod:`relocalize.experiments.ray_executor`: the same tasks on Ray (the only Ray user, imported lazily).

Importing this package imports neither the replay nor Ray.
"""
