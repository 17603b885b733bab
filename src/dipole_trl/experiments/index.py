"""The index of a results tree: one Markdown table of its grids, generated from the files.

Usage::

    python -m dipole_trl.experiments.index results --out results/README.md

Every grid lives at ``ROOT/<suite>/v<benchmark_version>/<grid>/`` (suite ``tabletop``,
``metaworld`` or ``libero``), and inside it in the grid's own tree,
``<model>/<task>-<level>/seed<N>/results.json`` (a single run is a grid of one cell),
beside what is generated from it: ``tables.md`` and ``tables.png`` (the tables command),
``grad_norms.md`` (the gradient norms), ``notes.md`` (a grid's reading, where it has one).
Tables over several grids live at ``ROOT/<suite>/combined/<name>/``.

Each ``results.json`` is read by :func:`dipole_trl.results_schema.read_run_results` and
checked against its place: its suite and benchmark version are those of its directory,
and its cell directory is the one its model, task, level and seed name. A file that breaks
the schema or sits in the wrong place is refused (:class:`~dipole_trl.results_schema.ResultsError`,
naming the file), never skipped: the index lists what is committed, all of it. A directory
of the layout without any ``results.json`` (LIBERO's benchmark table rows) is listed apart.

The index is one table a grid: suite, benchmark version, grid, models, tasks, levels,
seeds, cells, preset, trials a policy row (baselines after ``;`` where they differ), and
links to its tables, plot, gradient norms and notes. It is written atomically; a test
regenerates the committed ``results/README.md`` and compares, so the index cannot go
stale.

Examples:
    >>> import pathlib, tempfile
    >>> from dipole_trl.results_schema import write_results
    >>> root = pathlib.Path(tempfile.mkdtemp())
    >>> row = {"split": "iid", "policy": "trained", "successes": 9, "trials": 10,
    ...        "success_rate": 0.9}
    >>> _ = write_results(root / "tabletop/v3/close_box_L1/dipole/close_box-L1/seed42/results.json",
    ...                   [row], model="dipole", task="close_box", level="L1", seed=42,
    ...                   preset="quick", pretrained=None)
    >>> [(g.suite, g.version, g.name, g.models, g.cells) for g in find_grids(root)]
    [('tabletop', '3', 'close_box_L1', ('dipole',), 1)]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from dipole_trl.atomic import write_text_atomic
from dipole_trl.results_schema import ResultsError, RunResults, read_run_results

__all__ = ["SUITES", "GENERATED", "Grid", "find_grids", "render_index", "main"]

#: The suites of the layout, and how a task names its suite (the tabletop: any other task).
SUITES = ("tabletop", "metaworld", "libero")
#: What a grid directory may hold beside its cells, as the index links it.
GENERATED = (("tables.md", "tables"), ("tables.png", "plot"), ("grad_norms.md", "grad norms"),
             ("notes.md", "notes"))
COMBINED = "combined"
_VERSION = re.compile(r"v(\d+)")
_COMMAND = re.compile(r"`python -m dipole_trl\.experiments\.tables (.*?) --out ")


def suite_of(task: str) -> str:
    """The suite a task belongs to: ``metaworld/...``, ``libero/...``, else the tabletop.

    Examples:
        >>> suite_of("metaworld/box-close"), suite_of("libero/alphabet_soup"), suite_of("close_box")
        ('metaworld', 'libero', 'tabletop')
    """
    head = task.split("/", 1)[0] if "/" in task else ""
    return head if head in SUITES[1:] else "tabletop"


@dataclass(frozen=True)
class Grid:
    """One directory of the layout, as the index lists it (no cell: ``cells == 0``)."""

    path: Path
    suite: str
    version: str
    name: str
    models: tuple[str, ...] = ()
    tasks: tuple[str, ...] = ()
    levels: tuple[str, ...] = ()
    seeds: tuple[int, ...] = ()
    cells: int = 0
    presets: tuple[str, ...] = ()
    trials: str = ""
    #: for a table over several grids: the grid directories its command reads
    sources: tuple[str, ...] = ()


def _check_place(cell: RunResults, grid: Path, suite: str, version: str) -> None:
    where = cell.path
    if suite_of(cell.task) != suite:
        raise ResultsError(
            f"{where}: task {cell.task!r} is of the suite {suite_of(cell.task)!r}, "
            f"but the file is under {suite!r}"
        )
    if str(cell.benchmark_version) != version:
        raise ResultsError(
            f"{where}: benchmark_version {cell.benchmark_version!r}, but the file is under "
            f"v{version}"
        )
    expected = Path(cell.model) / f"{cell.task.replace('/', '-')}-{cell.level}" / f"seed{cell.seed}"
    if where.parent.relative_to(grid) != expected:
        raise ResultsError(
            f"{where}: the cell (model {cell.model!r}, task {cell.task!r}, level "
            f"{cell.level!r}, seed {cell.seed}) belongs in {grid / expected}"
        )


def _trials(cells: list[RunResults]) -> str:
    policy = sorted({r.trials for c in cells for r in c.rows if r.policy == "trained"})
    baseline = sorted(
        {r.trials for c in cells for r in c.rows if r.policy in ("untrained", "blind")}
    )
    text = ", ".join(map(str, policy))
    if baseline and baseline != policy:
        text += "; baselines " + ", ".join(map(str, baseline))
    return text


def _grid(path: Path, suite: str, version: str) -> Grid:
    cells = [read_run_results(p) for p in sorted(path.rglob("results.json"))]
    for cell in cells:
        _check_place(cell, path, suite, version)
    return Grid(
        path=path,
        suite=suite,
        version=version,
        name=path.name,
        models=tuple(sorted({c.label for c in cells})),
        tasks=tuple(sorted({c.task_name for c in cells})),
        levels=tuple(sorted({c.level for c in cells})),
        seeds=tuple(sorted({c.seed for c in cells})),
        cells=len(cells),
        presets=tuple(sorted({str(c.preset) for c in cells})),
        trials=_trials(cells),
    )


def _combined(path: Path, suite: str) -> Grid:
    sources: tuple[str, ...] = ()
    tables = path / "tables.md"
    if tables.is_file():
        found = _COMMAND.search(tables.read_text())
        if found:
            sources = tuple(found.group(1).split())
    return Grid(path=path, suite=suite, version="", name=path.name, sources=sources)


def find_grids(root: str | os.PathLike) -> list[Grid]:
    """Every directory ``root/<suite>/v<N>/<grid>/`` (and ``root/<suite>/combined/<name>/``),
    sorted by suite, version and name.

    Raises:
        ResultsError: a ``results.json`` that breaks the schema or sits in the wrong place
            (the message names the file).
        ValueError: a directory that does not fit the layout (named).
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"results directory {root} does not exist")
    grids = []
    for suite_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        if suite_dir.name not in SUITES:
            raise ValueError(f"{suite_dir}: not a suite of the layout {SUITES}")
        for version_dir in sorted(p for p in suite_dir.iterdir() if p.is_dir()):
            combined = version_dir.name == COMBINED
            found = _VERSION.fullmatch(version_dir.name)
            if not combined and not found:
                raise ValueError(
                    f"{version_dir}: expected v<benchmark version> or {COMBINED!r}"
                )
            for grid_dir in sorted(p for p in version_dir.iterdir() if p.is_dir()):
                if combined:
                    grids.append(_combined(grid_dir, suite_dir.name))
                else:
                    grids.append(_grid(grid_dir, suite_dir.name, found.group(1)))
    order = {s: i for i, s in enumerate(SUITES)}
    return sorted(
        grids,
        key=lambda g: (order[g.suite], g.version == "", int(g.version or 0), g.name),
    )


def _links(grid: Grid, base: Path) -> str:
    links = []
    for name, label in GENERATED:
        if (grid.path / name).is_file():
            links.append(f"[{label}]({_rel(grid.path / name, base)})")
    return ", ".join(links)


def _rel(path: Path, base: Path) -> str:
    return Path(os.path.relpath(path, base)).as_posix()


def _join(values) -> str:
    return ", ".join(f"`{v}`" if isinstance(v, str) else str(v) for v in values)


def render_index(root: str | os.PathLike, base: str | os.PathLike | None = None) -> str:
    """The index of ``root`` in Markdown, its links relative to ``base`` (the directory the
    index is written in; default ``root``). Raises as :func:`find_grids`."""
    root = Path(root)
    base = Path(root if base is None else base)
    grids = find_grids(root)
    head = ["suite", "version", "grid", "models", "tasks", "levels", "seeds", "cells",
            "preset", "trials a row", "links"]
    lines = [
        "# Results",
        "",
        "Generated from the files by `python -m dipole_trl.experiments.index results --out "
        "results/README.md` (do not edit; a test regenerates it). One grid a row, at "
        "`results/<suite>/v<benchmark version>/<grid>/`, its cells in "
        "`<model>/<task>-<level>/seed<N>/results.json`; the readings are in "
        "[`docs/results.md`](../docs/results.md).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    others = []
    for g in grids:
        if g.version == "":
            continue
        if g.cells == 0:
            others.append(g)
            continue
        row = [
            g.suite,
            f"v{g.version}",
            f"[`{g.name}`]({_rel(g.path, base)}/)",
            _join(g.models),
            _join(g.tasks),
            _join(g.levels),
            _join(g.seeds),
            str(g.cells),
            _join(g.presets),
            g.trials,
            _links(g, base),
        ]
        lines.append("| " + " | ".join(row) + " |")
    combined = [g for g in grids if g.version == ""]
    if combined:
        lines += ["", "Tables over several grids:", "", "| suite | tables | grids | links |",
                  "|---|---|---|---|"]
        for g in combined:
            sources = ", ".join(f"`{s}`" for s in g.sources)
            link = f"[`{g.name}`]({_rel(g.path, base)}/)"
            lines.append(f"| {g.suite} | {link} | {sources} | {_links(g, base)} |")
    if others:
        lines += ["", "Directories without a `results.json` (rows of another kind):", "",
                  "| suite | version | directory | files | links |", "|---|---|---|---|---|"]
        for g in others:
            files = sum(1 for p in g.path.rglob("*") if p.is_file())
            lines.append(
                f"| {g.suite} | v{g.version} | [`{g.name}`]({_rel(g.path, base)}/) | {files} "
                f"| {_links(g, base)} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.experiments.index",
        description="Write the index of a results tree (one Markdown table of its grids).",
    )
    parser.add_argument("root", help="the results tree (results/)")
    parser.add_argument("--out", required=True, help="Markdown file to write")
    args = parser.parse_args(argv)
    out = Path(args.out)
    try:
        text = render_index(args.root, out.parent)
    except ValueError as err:  # ResultsError included
        sys.stderr.write(f"{err}\n")
        return 2
    write_text_atomic(out, text)
    rows = sum(1 for line in text.splitlines() if line.startswith("| ") and "](" in line)
    sys.stdout.write(json.dumps({"out": str(out), "rows": rows}) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
