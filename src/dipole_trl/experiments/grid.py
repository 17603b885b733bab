"""The grid: one recipe run per cell (model x task x level x seed), resumable per cell.

Usage::

    # cells one after another on this machine
    python -m dipole_trl.experiments.grid --models dipole pc_dp3 --tasks close_box \\
        --levels L0 L1 --seeds 42 --preset quick --out runs/grid

    # the same cells spread over a Ray cluster (one cell per task, one GPU per cell
    # where the cluster has GPUs); --address local (or none) starts one on 127.0.0.1
    python -m dipole_trl.experiments.grid ... --engine ray --address HEAD:6379

    # flags after -- go to every cell's recipe run unchanged
    python -m dipole_trl.experiments.grid ... --out runs/grid -- --eval-trials 50 --num-epochs 40

    # then the paper's tables from the cells' results.json
    python -m dipole_trl.experiments.tables runs/grid --out runs/grid/tables.md

Each cell runs ``sys.executable -m dipole_trl.train --preset P --model M --task T
--level L --seed S --out DIR/<model>/<task>-<level>/seed<S> --data-dir DIR/data --resume
[extra flags]`` as a subprocess (the installed package's training job, also from a
wheel; ``--recipe FILE`` runs a script taking the same flags, ``--resume`` included,
instead); it trains,
evaluates IID and OOD (and its baselines) and writes the cell's ``results.json``. ``/``
in a task name (MetaWorld's ``metaworld/<name>``) becomes ``-`` in the cell's directory.

Resuming, at cell granularity:

- a cell whose ``results.json`` passes the tables' schema
  (:func:`~dipole_trl.results_schema.read_run_results`), holds rows and names this cell and
  preset is **done** and skipped;
- any other cell runs with ``--resume``: a killed one continues from its last periodic
  checkpoint ``checkpoints/step_*.pt`` (a fresh one starts from step 0); a corrupt
  ``results.json`` is moved aside to ``results.json.corrupt`` first, never counted;
- every attempt is recorded in the cell's ``status.json`` (atomic): ``state``
  (``running``, ``done``, ``failed``: exit status not 0, ``incomplete``: exit status 0
  without a valid ``results.json``, as after a stop), ``attempts``, ``returncode``,
  ``error_tail`` (the last lines of the run's output), the command; the run's whole
  output is appended to the cell's ``grid.log``. Failed and incomplete cells run again
  on the next call.

The tables refuse cells trained at two precisions, and ``--precision auto`` (the
``quick`` preset's) is bf16 on a CPU with AVX-512 BF16 or AMX and fp32 on others: a cell
that would train at another precision than the grid's finished cells is not run (state
``failed``, the reason in ``error_tail``). A grid spread over several kinds of machine
pins it: ``-- --precision fp32``.

``DIR/grid.json`` holds the grid's configuration (preset and pass-through flags) and
every cell ever asked for. A later call on the same ``DIR`` may add cells, but one with
another preset or other pass-through flags is refused (exit status 2), naming the
field; so is an unknown model, task or level, before anything runs, listing the valid
names. The command prints one JSON line ``{"done", "skipped", "failed"}`` (cell
directories) and exits 1 when a cell did not finish.

Ray: the workers must import ``dipole_trl`` and see ``DIR`` (and a ``--recipe``) at the same
paths (a shared file system); results are written by the worker into ``DIR``. Training one
cell over several GPUs stays ``torchrun``'s job (see the recipe).

What is where:

- :mod:`dipole_trl.experiments.grid_store`: the cells, their directories and commands,
  ``grid.json``, when a cell is done, its ``status.json``;
- :mod:`dipole_trl.experiments.grid_precision`: the precision policy above;
- :mod:`dipole_trl.experiments.grid_runner`: one cell's job as a subprocess, and the
  local engine;
- :mod:`dipole_trl.experiments.grid_ray`: the Ray engine;
- this module: the names and flags checked before anything is stored or run
  (:func:`check_names`, :func:`check_flags`), :func:`run_grid` and the command
  (:func:`main`); the names above that users hold are re-exported here.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from dipole_trl.atomic import remove_stale_temporaries
from dipole_trl.envs import LEVELS, task_class
from dipole_trl.experiments.grid_precision import other_precision, precision_here
from dipole_trl.experiments.grid_ray import run_on_ray
from dipole_trl.experiments.grid_runner import run_cell, run_locally
from dipole_trl.experiments.grid_store import (
    TRAIN_MODULE,
    GridCell,
    GridConfig,
    GridError,
    cell_command,
    cell_is_done,
    load_or_create_grid,
)
from dipole_trl.configs.encoders import ENTRY_POINT_GROUP, model_names, process_wide_model_names

__all__ = [
    "GridCell",
    "GridConfig",
    "GridError",
    "cell_command",
    "cell_is_done",
    "check_flags",
    "check_names",
    "load_or_create_grid",
    "main",
    "other_precision",
    "precision_here",
    "run_cell",
    "run_grid",
]


def check_names(
    models: Sequence[str], tasks: Sequence[str], levels: Sequence[str], seeds: Sequence[int]
) -> None:
    """Raises :class:`GridError` naming the first unknown model, task or level and the valid ones."""
    for model in models:
        if model not in model_names():
            raise GridError(
                f"--models: unknown model {model!r}; valid models are {list(model_names())}"
            )
        if model not in process_wide_model_names():
            raise GridError(
                f"--models: {model!r} is registered in this process only, and every cell is a "
                f"new process; publish its model class as an entry point of the group "
                f"{ENTRY_POINT_GROUP!r} (see dipole_trl.configs.encoders)"
            )
    for task in tasks:
        try:
            task_class(task)  # tabletop names, and MetaWorld's when that extra is installed
        except (ValueError, ImportError) as err:
            raise GridError(f"--tasks: {err}") from None
    for level in levels:
        if level not in LEVELS:
            raise GridError(f"--levels: unknown level {level!r}; valid levels are {list(LEVELS)}")
    for seed in seeds:
        if not 0 <= seed < 2**31:
            raise GridError(f"--seeds: got {seed}, expected 0 <= seed < 2**31")


def check_flags(cells: Sequence[GridCell], config: GridConfig, root: Path, data_dir: Path) -> None:
    """Parses every distinct model / task / level's command as the training job will.

    A bad ``--preset`` or pass-through flag is refused here, naming the flag, before
    ``grid.json`` stores it (once stored, a grid's configuration may not change).

    Raises:
        GridError: the job's own message (the flag, the value and what was expected).
    """
    from dipole_trl.train import parse_config  # the job's parser: torch, tyro

    seen = set()
    for cell in cells:
        if (cell.model, cell.task, cell.level) in seen:
            continue
        seen.add((cell.model, cell.task, cell.level))
        argv = cell_command(cell, root, config, data_dir)[3:]  # after python -m dipole_trl.train
        said = io.StringIO()
        try:
            with contextlib.redirect_stderr(said):
                parse_config(argv)
        except SystemExit as err:
            text = " ".join(f"{'' if err.code in (None, 2) else err.code} {said.getvalue()}"
                            .replace("│", " ").split())  # fmt: skip
            raise GridError(
                f"--preset {config.preset!r} / flags after -- {list(config.extra)} for "
                f"--models {cell.model}: {text}"
            ) from None


def run_grid(
    models: Sequence[str],
    tasks: Sequence[str],
    levels: Sequence[str],
    seeds: Sequence[int],
    *,
    preset: str,
    out: str | os.PathLike,
    extra: Sequence[str] = (),
    engine: Literal["local", "ray"] = "local",
    address: str | None = None,
    data_dir: str | os.PathLike | None = None,
    recipe: str | os.PathLike | None = None,
) -> dict[str, list[str]]:
    """Runs every cell not yet done; returns the cell directories ``done``, ``skipped``, ``failed``.

    Args:
        models, tasks, levels, seeds: the grid's axes (``make_policy`` names,
            :data:`~dipole_trl.envs.TASKS` or ``metaworld/<name>``, :data:`~dipole_trl.envs.LEVELS`).

    Keyword Args:
        preset (str): the recipe preset of every cell.
        out (path): the grid directory.
        extra (sequence of str): flags passed to every recipe run.
        engine (str): ``"local"`` (one cell after another) or ``"ray"``.
        address (str, optional): the Ray cluster; ``None`` / ``"local"``: a new local instance.
        data_dir (path, optional): demonstrations (default ``out/data``).
        recipe (path, optional): a recipe script run with the cell's flags (default
            ``python -m dipole_trl.train``, the package's job).

    Raises:
        GridError: an unknown name, or ``out`` holds a grid of another preset / flags.

    Examples:
        >>> from dipole_trl.experiments.grid import GridError, run_grid
        >>> try:
        ...     run_grid(["dipole"], ["close_box"], ["L9"], [42], preset="smoke", out="/tmp/g")
        ... except GridError as err:
        ...     print(str(err)[:29])
        --levels: unknown level 'L9'
    """
    check_names(models, tasks, levels, seeds)
    if recipe is not None:
        recipe = Path(recipe).resolve()
        if not recipe.is_file():
            raise GridError(
                f"--recipe: {recipe} is not a file; pass a script taking the job's flags "
                "(--resume included), or leave --recipe out for python -m dipole_trl.train"
            )
    root = Path(out).resolve()
    data_dir = Path(data_dir).resolve() if data_dir is not None else root / "data"
    config = GridConfig(preset=preset, extra=tuple(extra))
    cells = [GridCell(m, t, lv, s) for m in models for t in tasks for lv in levels for s in seeds]
    if recipe is None:  # what would lock the directory is refused before it is stored
        check_flags(cells, config, root, data_dir)
    remove_stale_temporaries(root)
    load_or_create_grid(root, config, cells)
    if engine == "local":
        statuses = run_locally(cells, root, config, data_dir, recipe)
    elif engine == "ray":
        statuses = run_on_ray(cells, root, config, data_dir, recipe, address)
    else:
        raise GridError(f"--engine: got {engine!r}, expected 'local' or 'ray'")
    summary: dict[str, list[str]] = {"done": [], "skipped": [], "failed": []}
    for cell, status in zip(cells, statuses):
        name = str(cell.directory(root).relative_to(root))
        if status.get("skipped"):
            summary["skipped"].append(name)
        else:
            summary["done" if status["state"] == "done" else "failed"].append(name)
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in argv:  # everything after -- belongs to the recipe
        cut = argv.index("--")
        argv, extra = argv[:cut], argv[cut + 1 :]
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.experiments.grid",
        description="One recipe run per cell (model x task x level x seed), resumable per cell.",
        epilog="Flags after -- are passed to every cell's recipe run.",
    )
    parser.add_argument(
        "--models",
        nargs="+",
        required=True,
        help=f"make_policy names: the built-in ones and the entry points of {ENTRY_POINT_GROUP!r}",
    )
    parser.add_argument(
        "--tasks",
        nargs="+",
        required=True,
        help="benchmark tasks (dipole_trl.envs.TASKS, metaworld/<name>)",
    )
    parser.add_argument(
        "--levels", nargs="+", required=True, help=f"randomization levels: {', '.join(LEVELS)}"
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[42], help="seeds (default 42)")
    parser.add_argument(
        "--preset", required=True, help="the recipe preset of every cell (paper, quick, smoke)"
    )
    parser.add_argument("--out", required=True, help="grid directory")
    parser.add_argument("--engine", choices=["local", "ray"], default="local")
    parser.add_argument(
        "--address",
        default=None,
        help="Ray cluster address; 'local' or none: a new instance on 127.0.0.1",
    )
    parser.add_argument("--data-dir", default=None, help="demonstrations (default OUT/data)")
    parser.add_argument(
        "--recipe",
        default=None,
        help=f"a recipe script run with each cell's flags (default python -m {TRAIN_MODULE})",
    )
    args = parser.parse_args(argv)
    # a stopped grid (SIGTERM: a scheduler, kill) unwinds so that the running cell's job
    # is stopped and waited for, not left running
    signal.signal(signal.SIGTERM, _terminated)
    try:
        summary = run_grid(
            args.models,
            args.tasks,
            args.levels,
            args.seeds,
            preset=args.preset,
            out=args.out,
            extra=extra,
            engine=args.engine,
            address=args.address,
            data_dir=args.data_dir,
            recipe=args.recipe,
        )
    except GridError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(summary))
    return 1 if summary["failed"] else 0


def _terminated(signum: int, frame) -> None:
    print(f"grid: stopped by signal {signal.Signals(signum).name}", file=sys.stderr, flush=True)
    sys.exit(128 + signum)


if __name__ == "__main__":
    sys.exit(main())
