"""The grid's store: its cells, their directories and commands, and what is recorded of them.

What is where:

- :class:`GridCell`: one cell (model x task x level x seed) and its directory
  ``DIR/<model>/<task>-<level>/seed<S>`` (``/`` in a task name becomes ``-``);
- :func:`cell_command`: the training job a cell runs (``python -m dipole_trl.train ...
  --resume``, or a ``--recipe`` script taking the same flags);
- :class:`GridConfig` and :func:`load_or_create_grid`: ``DIR/grid.json``, the preset and
  pass-through flags every cell shares and every cell ever asked for; another
  configuration in the same directory is refused (:class:`GridError`);
- :func:`cell_is_done`: a cell is done when its ``results.json`` passes the tables'
  schema, holds rows and names this cell and preset;
- :func:`read_status`: a cell's ``status.json`` (written by
  :mod:`dipole_trl.experiments.grid_runner`).

The engines that run cells (:mod:`dipole_trl.experiments.grid_runner`, one subprocess per
cell; :mod:`dipole_trl.experiments.grid_ray`, cells spread over Ray) and the command
(:mod:`dipole_trl.experiments.grid`) build on this.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from dipole_trl.atomic import write_json_atomic
from dipole_trl.results_schema import ResultsError, read_run_results

__all__ = [
    "GRID_FORMAT",
    "GRID_VERSION",
    "TRAIN_MODULE",
    "GridError",
    "GridCell",
    "GridConfig",
    "cell_command",
    "load_or_create_grid",
    "cell_is_done",
    "read_status",
]

GRID_FORMAT = "dipole_trl.grid"
GRID_VERSION = 1
#: The job each cell runs when no ``--recipe`` is given: ``python -m dipole_trl.train``.
TRAIN_MODULE = "dipole_trl.train"


class GridError(ValueError):
    """A grid that must not run: bad names, or a directory holding another configuration."""


@dataclass(frozen=True)
class GridCell:
    """One cell of the grid: one training run (model x task x level x seed) and its directory."""

    model: str
    task: str
    level: str
    seed: int

    def directory(self, root: str | os.PathLike) -> Path:
        """``root/<model>/<task>-<level>/seed<seed>`` (``/`` in a task name becomes ``-``)."""
        return (
            Path(root)
            / self.model
            / f"{self.task.replace('/', '-')}-{self.level}"
            / f"seed{self.seed}"
        )


@dataclass(frozen=True)
class GridConfig:
    """What every cell of one grid directory shares (stored in ``DIR/grid.json``)."""

    preset: str
    """The recipe preset of every cell."""
    extra: tuple[str, ...] = ()
    """Flags passed unchanged to every cell's recipe run."""


def cell_command(
    cell: GridCell,
    root: Path,
    config: GridConfig,
    data_dir: Path,
    recipe: Path | None = None,
    device: str | None = None,
) -> list[str]:
    """The training invocation of ``cell`` (always ``--resume``: a fresh cell starts at step 0).

    ``python -m dipole_trl.train``, or the script ``recipe`` when one is given.
    """
    job = ["-m", TRAIN_MODULE] if recipe is None else [str(recipe)]
    cmd = [
        sys.executable,
        *job,
        "--preset", config.preset,
        "--model", cell.model,
        "--task", cell.task,
        "--level", cell.level,
        "--seed", str(cell.seed),
        "--out", str(cell.directory(root)),
        "--data-dir", str(data_dir),
        "--resume",
    ]  # fmt: skip
    if device is not None and "--device" not in config.extra:
        cmd += ["--device", device]
    return cmd + list(config.extra)


def load_or_create_grid(
    root: Path, config: GridConfig, cells: Sequence[GridCell]
) -> dict[str, Any]:
    """Reads ``root/grid.json`` and refuses another configuration, or writes a new one.

    The cells asked for are added to the stored list (a grid may grow).
    """
    path = root / "grid.json"
    wanted = {"preset": config.preset, "extra": list(config.extra)}
    if path.exists():
        try:
            stored = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise GridError(
                f"{path}: not valid JSON ({err}); remove it or use another --out"
            ) from None
        if stored.get("format") != GRID_FORMAT or stored.get("version") != GRID_VERSION:
            raise GridError(
                f"{path}: format {stored.get('format')!r} version {stored.get('version')!r}, "
                f"expected {GRID_FORMAT!r} version {GRID_VERSION}"
            )
        for name, value in wanted.items():
            if stored.get(name) != value:
                raise GridError(
                    f"{path}: this directory holds a grid with {name} = {stored.get(name)!r}, "
                    f"this call asks for {name} = {value!r}; use another --out or the same {name}"
                )
    else:
        stored = {"format": GRID_FORMAT, "version": GRID_VERSION, **wanted, "cells": []}
    known = [tuple(c.values()) for c in stored["cells"]]
    for cell in cells:
        if tuple(asdict(cell).values()) not in known:
            stored["cells"].append(asdict(cell))
    root.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, stored)
    return stored


def cell_is_done(cell: GridCell, root: str | os.PathLike, preset: str) -> bool:
    """Whether the cell's ``results.json`` passes the tables' schema
    (:func:`~dipole_trl.results_schema.read_run_results`), holds rows and names this cell
    and preset."""
    path = cell.directory(root) / "results.json"
    if not path.exists():
        return False
    try:
        found = read_run_results(path)
    except ResultsError:
        return False
    ran = (found.model, found.task, found.level, found.seed, found.preset)
    return bool(found.rows) and ran == (cell.model, cell.task, cell.level, cell.seed, preset)


def read_status(path: Path) -> dict[str, Any]:
    """A cell's ``status.json``; ``{}`` where it is missing or unreadable."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
