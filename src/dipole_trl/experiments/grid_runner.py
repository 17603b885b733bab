"""The grid's subprocess runner: one cell's training job as a child process, recorded.

What is where:

- :func:`run_cell`: runs one cell (skipped when done; refused when it would train at
  another precision than the grid's finished cells,
  :mod:`dipole_trl.experiments.grid_precision`), streams the job's output to the cell's
  ``grid.log``, and writes its ``status.json``: ``state`` (``running``, ``done``,
  ``failed``: exit status not 0, ``incomplete``: exit status 0 without a valid
  ``results.json``, ``interrupted``: the grid was stopped), ``attempts``,
  ``returncode``, ``error_tail`` (the last :data:`ERROR_TAIL_CHARS` characters of its
  output), the command;
- :func:`run_locally`: the local engine, one cell after another on this machine.

Both engines call :func:`run_cell` (a Ray task calls it on a worker,
:mod:`dipole_trl.experiments.grid_ray`). A stopped grid stops the running job (SIGTERM,
then SIGKILL after :data:`STOP_GRACE_S`) and waits for it, so that its last checkpoint
stays and nothing is left running.
"""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from dipole_trl.atomic import remove_stale_temporaries, write_json_atomic
from dipole_trl.experiments.grid_precision import other_precision, precision_here
from dipole_trl.experiments.grid_store import (
    GridCell,
    GridConfig,
    cell_command,
    cell_is_done,
    read_status,
)

__all__ = ["ERROR_TAIL_CHARS", "STOP_GRACE_S", "run_cell", "run_locally"]

#: Characters of a failed run's output kept in its ``status.json``.
ERROR_TAIL_CHARS = 4000
#: Seconds a stopped grid waits for a cell's run to unwind after SIGTERM, before SIGKILL.
STOP_GRACE_S = 60.0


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
    status = read_status(status_path)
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


def run_locally(
    cells: Sequence[GridCell],
    root: Path,
    config: GridConfig,
    data_dir: Path,
    recipe: Path | None,
) -> list[dict[str, Any]]:
    """The local engine: :func:`run_cell` for each cell, one after another."""
    return [run_cell(cell, root, config, data_dir, recipe) for cell in cells]
