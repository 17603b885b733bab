"""The paper's experiment as commands.

The grid (``python -m dipole_trl.experiments.grid --models ... --tasks ... --levels ...
--seeds ... --preset P --out DIR [--engine ray]``): one training run per cell (model x
task x level x seed), resumable per cell, locally or on Ray.

- :mod:`~dipole_trl.experiments.grid`: the command, its checks and ``run_grid``;
- :mod:`~dipole_trl.experiments.grid_store`: cells, their directories and commands,
  ``grid.json``, when a cell is done, its ``status.json``;
- :mod:`~dipole_trl.experiments.grid_precision`: no cell trained at another precision
  than the grid's finished cells;
- :mod:`~dipole_trl.experiments.grid_runner`: one cell's job as a subprocess (the local
  engine); :mod:`~dipole_trl.experiments.grid_ray`: the Ray engine.

The tables (``python -m dipole_trl.experiments.tables DIR --out FILE.md``): the comparison
tables (cross-task, cross-level, dispersion, emergence, MetaWorld, ablation) and a plot
from a grid's ``results.json`` files.

- :mod:`~dipole_trl.experiments.tables`: the command;
- :mod:`~dipole_trl.experiments.results`: the files read through
  :mod:`dipole_trl.results_schema` (the schema, below this package), and the checks that
  one table's cells were made alike and that pooled seeds differ in nothing else;
- :mod:`~dipole_trl.experiments.rates`: success rates and their intervals (Wilson for one
  seed; several seeds pooled with their spread);
- :mod:`~dipole_trl.experiments.table_entries`: what one entry covers;
  :mod:`~dipole_trl.experiments.table_builders`: the tables;
  :mod:`~dipole_trl.experiments.table_rendering`: Markdown and the plot;
- :mod:`~dipole_trl.experiments.paper`: the paper's own numbers, for orientation.

:mod:`~dipole_trl.experiments.grad_norms` (``python -m dipole_trl.experiments.grad_norms``):
the per-encoder gradient norms (Eq. 1) of a grid's cells.

(Submodules are not imported here, so ``python -m`` runs each of them once.)
"""
