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
    python -m dipole_trl.experiments.tables runs/grid --out docs/grid_tables.md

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
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

from dipole_trl.atomic import remove_stale_temporaries, write_json_atomic
from dipole_trl.envs import LEVELS, task_class
from dipole_trl.configs.encoders import ENTRY_POINT_GROUP, model_names, process_wide_model_names
from dipole_trl.results_schema import ResultsError, read_run_results

__all__ = ["GridCell", "GridConfig", "GridError", "cell_is_done", "main", "run_cell", "run_grid"]

GRID_FORMAT = "dipole_trl.grid"
GRID_VERSION = 1
#: Characters of a failed run's output kept in its ``status.json``.
ERROR_TAIL_CHARS = 4000
#: Seconds a stopped grid waits for a cell's run to unwind after SIGTERM, before SIGKILL.
STOP_GRACE_S = 60.0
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


def _read_status(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def run_cell(
    cell: GridCell,
    root: str | os.PathLike,
    config: GridConfig,
    data_dir: str | os.PathLike,
    recipe: str | os.PathLike | None = None,
    device: str | None = None,
) -> dict[str, Any]:
    """Runs one cell's recipe as a subprocess and returns (and writes) its ``status.json``.

    Called by both engines (a Ray task calls it on a worker). A done cell is not run.
    """
    root, out = Path(root), cell.directory(root)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out)  # a killed grid's half-written status.json
    status_path = out / "status.json"
    status = _read_status(status_path)
    if cell_is_done(cell, root, config.preset):
        return {**status, "state": "done", "skipped": True}
    results = out / "results.json"
    if results.exists():  # unreadable or of another cell: never counted, kept for a look
        os.replace(results, out / "results.json.corrupt")
    recipe = None if recipe is None else Path(recipe)
    cmd = cell_command(cell, root, config, Path(data_dir), recipe, device)
    # The tables refuse cells of two precisions: refuse before training, not after it.
    here = precision_here(cell, root, config, Path(data_dir), device)
    other = None if here is None else other_precision(root, here)
    if other is not None:
        status = {
            **asdict(cell),
            "state": "failed",
            "attempts": int(status.get("attempts", 0)),
            "command": cmd,
            "error_tail": (
                f"not run: on this machine the cell trains at {here}, but {other[1]} trained "
                f"at {other[0]}, and cells of two precisions cannot share a table. Run it "
                f"where --precision auto gives {other[0]}, or start a grid in another --out "
                f"with -- --precision {other[0]} (or fp32) beside the other flags."
            ),
        }
        write_json_atomic(status_path, status)
        print(f"{out}: {status['error_tail']}", file=sys.stderr)
        return {**status, "skipped": False}
    status = {
        **asdict(cell),
        "state": "running",
        "attempts": int(status.get("attempts", 0)) + 1,
        "command": cmd,
        "started": time.time(),
    }
    write_json_atomic(status_path, status)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    t0 = time.perf_counter()
    tail: collections.deque[str] = collections.deque()
    with open(out / "grid.log", "a") as log:
        log.write(f"\n=== attempt {status['attempts']}: {' '.join(cmd)}\n")
        log.flush()
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
        )
        try:
            # streamed line by line: a killed attempt's output is in grid.log up to the kill
            for line in proc.stdout:
                _keep(log, tail, line)
            proc.wait()
        except BaseException:  # the grid is stopped: stop the run too, and wait for it
            _keep(log, tail, _stop_child(proc))
            status.update(
                state="interrupted",
                returncode=proc.returncode,
                seconds=round(time.perf_counter() - t0, 1),
                finished=time.time(),
                error_tail="".join(tail)[-ERROR_TAIL_CHARS:],
            )
            write_json_atomic(status_path, status)
            raise
    done = proc.returncode == 0 and cell_is_done(cell, root, config.preset)
    status.update(
        state="done" if done else ("failed" if proc.returncode else "incomplete"),
        returncode=proc.returncode,
        seconds=round(time.perf_counter() - t0, 1),
        finished=time.time(),
        error_tail=None if done else "".join(tail)[-ERROR_TAIL_CHARS:],
    )
    write_json_atomic(status_path, status)
    return {**status, "skipped": False}


def _keep(log, tail: collections.deque, text: str) -> None:
    """Appends ``text`` to the cell's log (flushed) and to the tail kept for ``status.json``."""
    if not text:
        return
    log.write(text)
    log.flush()
    tail.append(text)
    while len(tail) > 1 and sum(map(len, tail)) - len(tail[0]) >= ERROR_TAIL_CHARS:
        tail.popleft()


def _stop_child(proc: subprocess.Popen) -> str:
    """SIGTERM to a cell's run (it unwinds, its last checkpoint stays), then waits for it;
    SIGKILL after :data:`STOP_GRACE_S`. Returns the output it wrote meanwhile."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        rest, _ = proc.communicate(timeout=STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        rest, _ = proc.communicate()
    return rest or ""


def _run_local(cells, root, config, data_dir, recipe) -> list[dict[str, Any]]:
    return [run_cell(cell, root, config, data_dir, recipe) for cell in cells]


def _run_ray(cells, root, config, data_dir, recipe, address: str | None) -> list[dict[str, Any]]:
    try:
        import ray
    except ImportError as err:
        raise ImportError(
            "--engine ray needs Ray: pip install 'dipole_trl[grid]' (or pip install 'ray>=2.9')"
        ) from err
    local = address in (None, "", "local")
    if local:  # a fresh instance on this machine, reachable on 127.0.0.1 only
        ray.init(
            address="local",
            _node_ip_address="127.0.0.1",
            include_dashboard=False,
            log_to_driver=False,
        )
    else:
        ray.init(address=address, log_to_driver=False)
    try:
        gpus = ray.cluster_resources().get("GPU", 0) >= 1
        # One cell per Ray task; the cell's subprocess sees the GPU Ray assigned it.
        task = ray.remote(num_cpus=1, num_gpus=1 if gpus else 0, max_retries=0)(run_cell)
        device = "cuda" if gpus else None
        script = None if recipe is None else str(recipe)
        refs = {
            task.remote(c, str(root), config, str(data_dir), script, device): c for c in cells
        }
        statuses: dict[GridCell, dict[str, Any]] = {}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            cell = refs[ready[0]]
            try:
                statuses[cell] = ray.get(ready[0])
            except Exception as err:  # the worker died: recorded like a failed run
                status = {**_read_status(cell.directory(root) / "status.json"), **asdict(cell)}
                status.update(
                    state="failed", error_tail=f"ray task failed: {err!r}"[-ERROR_TAIL_CHARS:]
                )
                write_json_atomic(cell.directory(root) / "status.json", status)
                statuses[cell] = {**status, "skipped": False}
        return [statuses[c] for c in cells]
    finally:
        ray.shutdown()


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
        statuses = _run_local(cells, root, config, data_dir, recipe)
    elif engine == "ray":
        statuses = _run_ray(cells, root, config, data_dir, recipe, address)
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
    # Through the importable module, so that Ray ships run_cell by reference, not by value.
    from dipole_trl.experiments.grid import main as _main

    sys.exit(_main())
