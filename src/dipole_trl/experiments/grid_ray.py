"""The grid's Ray engine: the cells spread over a Ray cluster, one Ray task per cell.

:func:`run_on_ray` connects to ``address`` (``None`` / ``"local"``: a fresh instance on
this machine, reachable on 127.0.0.1 only), submits one task per cell that calls
:func:`~dipole_trl.experiments.grid_runner.run_cell` on a worker (one GPU per task where
the cluster has GPUs, and the job then runs with ``--device cuda``), and records a task
whose worker died as a failed cell. The workers must import ``dipole_trl`` and see the
grid directory (and a ``--recipe``) at the same paths (a shared file system); results are
written by the worker into the grid directory. Training one cell over several GPUs stays
``torchrun``'s job (see the recipe).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from dipole_trl.atomic import write_json_atomic
from dipole_trl.experiments.grid_runner import ERROR_TAIL_CHARS, run_cell
from dipole_trl.experiments.grid_store import GridCell, GridConfig, read_status

__all__ = ["run_on_ray"]


def run_on_ray(
    cells: Sequence[GridCell],
    root: Path,
    config: GridConfig,
    data_dir: Path,
    recipe: Path | None,
    address: str | None,
) -> list[dict[str, Any]]:
    """Runs ``cells`` as Ray tasks; returns their statuses in the order of ``cells``.

    Raises:
        ImportError: Ray is not installed (naming the extra to install).
    """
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
                status = {**read_status(cell.directory(root) / "status.json"), **asdict(cell)}
                status.update(
                    state="failed", error_tail=f"ray task failed: {err!r}"[-ERROR_TAIL_CHARS:]
                )
                write_json_atomic(cell.directory(root) / "status.json", status)
                statuses[cell] = {**status, "skipped": False}
        return [statuses[c] for c in cells]
    finally:
        ray.shutdown()
