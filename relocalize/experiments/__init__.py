"""Experiments built on the replay: prior-sensitivity sweeps and the kidnap study (docs/experiments.md).

- :mod:`relocalize.experiments.sweep` and :mod:`relocalize.experiments.axes`: the sweep spec (TOML), its
  validation, the derived axes and the lazy expansion into run tasks with stable ids.
- :mod:`relocalize.experiments.runner`: :func:`~relocalize.experiments.runner.run_sweep`, the sweep's
  table schema, resuming, :func:`~relocalize.experiments.runner.read_results` and the executor factory.
- :mod:`relocalize.experiments.scoring`: the default run function (replay one task, score it).
- :mod:`relocalize.experiments.kidnap` and :mod:`relocalize.experiments.kidnap_summary`: the
  kidnapped-robot study and its summary.
- :mod:`relocalize.experiments.executors`: jobs, failure rows, the serial and process-pool executors;
  :mod:`relocalize.experiments.threads`: worker start-up; :mod:`relocalize.experiments.ray_executor`:
  the same jobs on Ray (the only Ray user, imported only when asked for).
- :mod:`relocalize.experiments.results`: the one cell format, the append-only store, typed reads.

Importing this package imports neither the replay nor Ray.
"""
