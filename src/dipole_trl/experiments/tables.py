"""The paper's comparison tables from a grid's ``results.json`` files, and a plot of them.

Usage::

    python -m dipole_trl.experiments.tables DIR [DIR ...] --out FILE.md [--plot FILE.png] [--threshold 0.01]

Reads every ``DIR/**/results.json`` of each ``DIR`` (nothing else; several grids make one
set of tables) of this schema, one file per cell
(model x task x level x seed), as the evaluation suite writes it::

    {"format": "dipole_trl.results", "version": 1, "benchmark_version": 2, "preset": "quick",
     "model": "dipole", "task": "close_box", "level": "L1", "seed": 42,
     "pretrained": null,            # or the path / label of an encoder checkpoint
     "rows": [{"split": "iid" | "ood", "variant": null | str, "masked": null | "rgb" | "point_cloud" | "both",
               "policy": "trained" | "untrained" | "blind" | "expert",
               "successes": 12, "trials": 50, "success_rate": 0.24}, ...]}

and writes, in Markdown (``docs/experiments.md`` describes each table):

- the cross-task table (each task pooled over levels, splits and seeds; Table 1),
- the cross-level table (each level pooled over tasks; Table S3),
- the relative dispersion table (Table S4) as the coefficient of variation, population
  standard deviation / mean, of a model's per-task and per-level rates,
- the emergence table (Table S5): settings (task, level) where every single-modality
  model (``rgb_*``, ``pc_*``) that ran is at or below ``--threshold``, DIPOLE beside them,
- when MetaWorld cells are present, their L0 IID rates beside DP3's published per-task
  success (DP3's Table XVIII, :data:`~dipole_trl.experiments.paper.DP3_METAWORLD`),
- the ablation table in Table 2's layout (rows: DIPOLE, its four ablations, RGB-only,
  point-cloud-only; columns: level x split), one per task.

Every rate is ``successes / trials`` pooled over the rows it covers, printed with its
trials and a 95 % Wilson score interval; the seeds of a setting (cells that differ in
nothing but the training seed) are pooled into one entry that reports each seed's
successes / trials, their mean and a 95 % interval that includes the seed-to-seed
spread (:mod:`dipole_trl.experiments.rates` says how it is computed; with one seed it is
the Wilson interval, unchanged); blind replay and the untrained network sit
beside each setting; a cell no result covers is printed ``missing``, never 0. Only a
run's own rows enter these tables: ``masked`` null and ``variant`` null, or the layout
variant the run trained on (``config.variant``), which makes it a task of its own,
``pick_soup (shuffled)``. The paper's numbers
(:mod:`dipole_trl.experiments.paper`, another simulator) are a separate, labelled column;
the paper's average only beside its own tasks.

Bad input: a file that is not valid JSON or breaks the schema is reported (stderr and
the "skipped" list of the output) and skipped; the grid re-runs that cell. Cells of
different ``benchmark_version`` (per task and level), ``preset``, training setting
(:data:`SETTING_FIELDS` of the file's ``config``, where it has one) or precision training
ran at (``train.precision``: ``--precision auto`` is bf16 on a CPU with AVX-512 BF16 or
AMX and fp32 elsewhere) are never mixed: the
command refuses, naming the field, its values and a file of each. Two files for the same cell are refused.
Seeds of one setting whose stored ``config`` differs in anything but the seed and the
run's paths (:data:`~dipole_trl.experiments.results.SEED_FREE_FIELDS`) are not pooled:
the command refuses, naming the field and the two files.

What is where:

- :mod:`dipole_trl.experiments.results`: the files read, and the checks that they were made
  alike (:func:`~dipole_trl.experiments.results.check_consistent`,
  :func:`~dipole_trl.experiments.results.check_seeds_alike`);
- :mod:`dipole_trl.experiments.rates`: rates and their intervals, one seed's and several's;
- :mod:`dipole_trl.experiments.table_entries`: what one entry covers, and
  :class:`~dipole_trl.experiments.table_entries.ResultTable`;
- :mod:`dipole_trl.experiments.table_builders`: the tables above;
- :mod:`dipole_trl.experiments.table_rendering`: the Markdown document and the plot;
- this module: the command (:func:`main`), and the names above re-exported.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from dipole_trl.atomic import write_text_atomic
from dipole_trl.experiments.rates import (
    Rate,
    SeedsRate,
    coefficient_of_variation,
    pool_seeds,
    wilson_interval,
)
from dipole_trl.experiments.results import check_consistent, check_seeds_alike, load_results
from dipole_trl.experiments.table_builders import build_tables
from dipole_trl.experiments.table_entries import ResultTable, display_name
from dipole_trl.experiments.table_rendering import plot_tables, render_markdown
from dipole_trl.results_schema import ResultsError

__all__ = [
    "ResultsError",
    "Rate",
    "SeedsRate",
    "pool_seeds",
    "wilson_interval",
    "coefficient_of_variation",
    "load_results",
    "check_consistent",
    "check_seeds_alike",
    "ResultTable",
    "display_name",
    "build_tables",
    "render_markdown",
    "plot_tables",
    "main",
]


def main(argv: list[str] | None = None) -> int:
    """The command (module docstring): writes ``--out`` and the plot, prints one JSON line
    ``{"out", "plot", "cells", "skipped"}``; returns 0, or 2 where the cells are refused
    (the reason on stderr).

    Examples:
        >>> import pathlib, tempfile
        >>> from dipole_trl.results_schema import write_results
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> row = {"split": "iid", "policy": "trained", "successes": 9, "trials": 10,
        ...        "success_rate": 0.9}
        >>> _ = write_results(root / "grid" / "results.json", [row], model="dipole",
        ...     task="close_box", level="L1", seed=42, preset="quick", pretrained=None)
        >>> main([str(root / "grid"), "--out", str(root / "tables.md")])  # doctest: +ELLIPSIS
        {"out": ".../tables.md", "plot": ".../tables.png", "cells": 1, "skipped": 0}
        0
        >>> "0.90 (9/10) [0.60, 0.98]" in (root / "tables.md").read_text()
        True
    """
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.experiments.tables",
        description="Write the paper's comparison tables from DIR/**/results.json of each DIR.",
    )
    parser.add_argument(
        "dirs",
        nargs="+",
        metavar="DIR",
        help="grid output directories holding the cells' results.json (several: one table)",
    )
    parser.add_argument("--out", required=True, help="Markdown file to write")
    parser.add_argument("--plot", default=None, help="PNG to write (default: --out with .png)")
    parser.add_argument(
        "--threshold",
        type=float,
        default=0.01,
        help="emergence: a single-modality model at or below this rate fails (paper: 0.01)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    out = Path(args.out)
    plot = Path(args.plot) if args.plot else out.with_suffix(".png")
    try:
        cells, skipped = load_results(*args.dirs)
        tables = build_tables(cells, threshold=args.threshold)
    except (ValueError, FileNotFoundError) as err:
        sys.stderr.write(f"error: {err}\n")
        return 2
    for _, why in skipped:
        sys.stderr.write(f"skipped: {why}\n")
    plot_tables(tables, plot)
    rel = os.path.relpath(plot, out.parent)
    command = "python -m dipole_trl.experiments.tables " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    text = render_markdown(tables, cells, skipped, command=command, plot=rel)
    write_text_atomic(out, text)
    sys.stdout.write(
        json.dumps(
            {"out": str(out), "plot": str(plot), "cells": len(cells), "skipped": len(skipped)}
        )
        + "\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
