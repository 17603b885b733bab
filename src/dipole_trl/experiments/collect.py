"""Finished cells of a running grid into the committed results tree, as they come.

Usage::

    python -m dipole_trl.experiments.collect runs/seeds/pick_soup_L1_s43 \\
        results/tabletop/v5/pick_soup_L1 [--dry-run]

A grid's directory holds checkpoints, logs and videos that are never committed; its cells'
``results.json`` are what the tables read. This copies each finished cell's
``results.json`` (one that passes the tables' schema,
:func:`~dipole_trl.results_schema.read_run_results`) from ``SRC`` to the same relative
place under ``DST`` (``<model>/<task>-<level>/seed<N>/results.json``), atomically, and
leaves unfinished cells alone, so it can be called after every cell of a grid that runs
for days. A cell ``DST`` already holds with the same content is skipped; with other
content it is refused by name (``DST`` is a record: rerun into another grid directory
instead), and nothing is copied. Paths in the files are already relative to them
(:func:`~dipole_trl.results_schema.relative_paths`). Prints one JSON line: the cells
copied, already there, and unfinished.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from dipole_trl.atomic import write_atomic
from dipole_trl.results_schema import ResultsError, read_run_results

__all__ = ["collect", "main"]


def collect(src: str | Path, dst: str | Path, *, dry_run: bool = False) -> dict[str, list[str]]:
    """Copies ``src``'s finished cells under ``dst`` (module docstring); returns
    ``{"copied": [...], "present": [...], "unfinished": [...]}`` of cell directories
    relative to ``src``.

    Raises:
        FileNotFoundError: ``src`` is not a directory.
        ValueError: a cell of ``dst`` differs from ``src``'s (named, with both files).
    """
    src, dst = Path(src), Path(dst)
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: no grid directory there")
    plan: list[tuple[Path, Path]] = []
    out: dict[str, list[str]] = {"copied": [], "present": [], "unfinished": []}
    for status in sorted(src.rglob("status.json")):  # one per cell the grid started
        cell = status.parent
        name = str(cell.relative_to(src))
        mine = cell / "results.json"
        try:
            read_run_results(mine)
        except (ResultsError, FileNotFoundError):
            out["unfinished"].append(name)
            continue
        theirs = dst / name / "results.json"
        if theirs.is_file():
            if json.loads(theirs.read_text()) != json.loads(mine.read_text()):
                raise ValueError(
                    f"{theirs} holds another result of the cell {name} than {mine}; the "
                    "committed file is kept: collect the new run into another grid directory"
                )
            out["present"].append(name)
            continue
        plan.append((mine, theirs))
        out["copied"].append(name)
    if not dry_run:
        for mine, theirs in plan:
            data = mine.read_bytes()
            write_atomic(theirs, lambda f, data=data: f.write(data))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.experiments.collect", description=__doc__.split("\n")[0]
    )
    parser.add_argument("src", help="a grid's --out")
    parser.add_argument("dst", help="the results directory its cells go to")
    parser.add_argument("--dry-run", action="store_true", help="say what would be copied")
    args = parser.parse_args(argv)
    try:
        done = collect(args.src, args.dst, dry_run=args.dry_run)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(done))
    return 0


if __name__ == "__main__":
    sys.exit(main())
