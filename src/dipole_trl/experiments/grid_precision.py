"""The grid's precision policy: a cell is not trained at another precision than the grid's
finished cells.

The tables refuse cells trained at two precisions, and ``--precision auto`` (the
``quick`` preset's) is bf16 on a CPU with AVX-512 BF16 or AMX and fp32 on others: a grid
spread over several kinds of machine would otherwise find out after training. So, before
a cell runs, :func:`precision_here` resolves the precision the cell's flags give on this
machine (as the training job resolves it) and :func:`other_precision` looks for a
finished cell of the grid that trained at another; the runner
(:func:`~dipole_trl.experiments.grid_runner.run_cell`) then records the cell ``failed``
without running it. A grid over several kinds of machine pins it: ``-- --precision fp32``.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

from dipole_trl.experiments.grid_store import GridCell, GridConfig, cell_command
from dipole_trl.results_schema import ResultsError, read_run_results

__all__ = ["precision_here", "other_precision"]


def precision_here(
    cell: GridCell, root: Path, config: GridConfig, data_dir: Path, device: str | None = None
) -> str | None:
    """The precision ``cell`` would train at on this machine, ``"fp32"`` or ``"bf16"``:
    ``--precision auto`` (the ``quick`` preset's) is bf16 on a CPU with AVX-512 BF16 or AMX
    and on a bf16 GPU, fp32 elsewhere. ``None`` when the training job's parser refuses the
    flags: a ``--recipe``'s own flags are the script's business."""
    from dipole_trl.runtime import resolve_device
    from dipole_trl.train import parse_config
    from dipole_trl.optim import autocast_dtype

    try:
        with contextlib.redirect_stderr(io.StringIO()):
            cfg = parse_config(cell_command(cell, root, config, data_dir, None, device)[3:])
    except SystemExit:
        return None
    return "fp32" if autocast_dtype(cfg.precision, resolve_device(cfg.device)) is None else "bf16"


def other_precision(root: Path, precision: str) -> tuple[str, Path] | None:
    """A finished cell of the grid in ``root`` that trained at another precision than
    ``precision``: ``(its precision, its results.json)``, or ``None``."""
    for path in sorted(root.rglob("results.json")):
        try:
            found = read_run_results(path)
        except ResultsError:
            continue
        if found.precision not in (None, precision):
            return found.precision, path
    return None
