"""The paper's experiment as commands.

- :mod:`dipole_trl.experiments.grid`: ``python -m dipole_trl.experiments.grid --models ...
  --tasks ... --levels ... --seeds ... --preset P --out DIR [--engine ray]`` runs one
  recipe run per cell (model x task x level x seed), resumable per cell, locally or on Ray.
- :mod:`dipole_trl.experiments.tables`: ``python -m dipole_trl.experiments.tables DIR --out FILE.md``
  writes the comparison tables (cross-task, cross-level, dispersion, emergence, ablation)
  and a plot from a grid's ``results.json`` files.
- :mod:`dipole_trl.experiments.results`: a grid's ``results.json`` files read through
  :mod:`dipole_trl.results_schema` (the schema, below this package), and the check that
  one table's cells agree.
- :mod:`dipole_trl.experiments.paper`: the paper's own numbers, for orientation.

(Submodules are not imported here, so ``python -m`` runs each of them once.)
"""
