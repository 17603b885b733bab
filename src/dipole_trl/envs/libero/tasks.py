"""LIBERO's task names: a suite and a task (index or name), and the paper's four short names.

Every spelling of a task gives one :class:`~dipole_trl.envs.libero.sim.LiberoSim` subclass,
whose ``TASK`` is the short name where it has one, else ``"libero/<suite>/<LIBERO name>"``.

Examples:
    >>> PAPER_TASKS["libero/butter"]
    ('libero_object', 6)
    >>> MAX_STEPS["libero_object"]
    280
"""

from __future__ import annotations

import functools

from dipole_trl.envs.libero.compat import quiet, require_libero
from dipole_trl.envs.libero.sim import LiberoSim

__all__ = ["LIBERO_PREFIX", "MAX_STEPS", "PAPER_TASKS", "libero_task_class", "libero_task_names"]

LIBERO_PREFIX = "libero/"
#: The paper's four pick tasks (LIBERO-Object) by their short names: (suite, task index).
PAPER_TASKS = {
    "libero/alphabet_soup": ("libero_object", 0),
    "libero/tomato_sauce": ("libero_object", 5),
    "libero/butter": ("libero_object", 6),
    "libero/orange_juice": ("libero_object", 9),
}
#: Control steps of an evaluation episode per suite (after the settle steps): the
#: limits LIBERO's published evaluations use; a suite not listed (LIBERO-PRO's
#: variants) takes the one its name starts with, else 600 (LIBERO's own default).
MAX_STEPS = {
    "libero_spatial": 220,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
    "libero_90": 400,
}


@functools.cache
def _suite_tasks(suite: str) -> tuple[str, ...]:
    """The task names of a LIBERO suite, in its order."""
    libero = require_libero()
    suites = libero.benchmark.get_benchmark_dict()
    if suite not in suites:
        raise ValueError(f"unknown LIBERO suite {suite!r}; valid suites are {sorted(suites)}")
    with quiet():
        bench = suites[suite]()
    return tuple(bench.get_task(i).name for i in range(bench.n_tasks))


def libero_task_names(suite: str = "libero_object") -> list[str]:
    """The tasks of ``suite`` as ``"libero/<suite>/<name>"`` (needs the extra)."""
    return [f"{LIBERO_PREFIX}{suite}/{name}" for name in _suite_tasks(suite)]


def _parse(task: str) -> tuple[str, int]:
    if task in PAPER_TASKS:
        return PAPER_TASKS[task]
    parts = task.removeprefix(LIBERO_PREFIX).split("/")
    if len(parts) != 2:
        raise ValueError(
            f"unknown LIBERO task {task!r}; expected 'libero/<suite>/<task name or index>' "
            f"or one of {sorted(PAPER_TASKS)}"
        )
    suite, name = parts
    names = _suite_tasks(suite)
    if name.isdigit() and int(name) < len(names):
        return suite, int(name)
    if name in names:
        return suite, names.index(name)
    raise ValueError(
        f"unknown task {name!r} of LIBERO suite {suite!r}; valid are indices 0-{len(names) - 1} "
        f"or {list(names)}"
    )


def libero_task_class(task: str) -> type[LiberoSim]:
    """The simulator class of a LIBERO task name; the spellings of one task give one class.

    Names: ``"libero/<suite>/<index>"``, ``"libero/<suite>/<LIBERO task name>"``, and the
    paper's four as ``"libero/alphabet_soup"``, ``"libero/tomato_sauce"``,
    ``"libero/butter"``, ``"libero/orange_juice"``.

    Raises:
        ValueError: an unknown suite or task (the message lists the valid ones).
        ImportError: the ``libero`` extra is missing.
    """
    return _task_class(*_parse(task))


@functools.cache
def _task_class(suite: str, index: int) -> type[LiberoSim]:
    short = {v: k for k, v in PAPER_TASKS.items()}
    name = short.get((suite, index), f"{LIBERO_PREFIX}{suite}/{_suite_tasks(suite)[index]}")
    limit = next((v for k, v in MAX_STEPS.items() if suite.startswith(k)), 600)
    camel = "".join(p.capitalize() for p in name.removeprefix(LIBERO_PREFIX).replace("/", "_").split("_"))
    return type(
        f"Libero{camel}",
        (LiberoSim,),
        {"SUITE": suite, "TASK_INDEX": index, "TASK": name, "MAX_STEPS": limit, "__module__": __name__},
    )
