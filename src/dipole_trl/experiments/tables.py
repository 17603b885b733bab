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
trials and a 95 % Wilson score interval; blind replay and the untrained network sit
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
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dipole_trl.atomic import write_atomic, write_text_atomic
from dipole_trl.experiments.paper import (
    DP3_METAWORLD,
    PAPER_ABLATION,
    PAPER_CROSS_LEVEL,
    PAPER_CROSS_TASK,
    PAPER_DISPERSION,
    PAPER_EMERGENCE,
)
from dipole_trl.experiments.results import check_consistent, load_results
from dipole_trl.configs.encoders import model_class, model_names
from dipole_trl.results_schema import SPLITS, ResultsError, Row, RunResults

__all__ = [
    "ResultsError",
    "Rate",
    "wilson_interval",
    "coefficient_of_variation",
    "load_results",
    "check_consistent",
    "ResultTable",
    "build_tables",
    "render_markdown",
    "plot_tables",
    "main",
]


Z95 = 1.959963984540054  # two-sided 95 % normal quantile

TASK_ORDER = ("close_box", "stack_cube", "pick_soup", "pick_butter", "pick_juice", "pick_tomato")
ABLATION_ROWS = (
    "dipole",
    "dipole_no_residual",
    "dipole_no_dropout",
    "dipole_concat",
    "dipole_early_fusion",
    "rgb_resnet18",
    "pc_dp3",
)
MISSING = "missing"


# ----------------------------------------------------------------------------- rates
def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default).

    Examples:
        >>> lo, hi = wilson_interval(12, 50)
        >>> round(lo, 4), round(hi, 4)
        (0.143, 0.3741)
    """
    if trials <= 0 or not 0 <= successes <= trials:
        raise ValueError(
            f"wilson_interval: need 0 <= successes <= trials, trials > 0; got {successes}/{trials}"
        )
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z / (1 + z2 / trials) * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials))
    # (rounding can push a bound past p at p = 0 or 1)
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


@dataclass(frozen=True)
class Rate:
    """``successes / trials`` pooled over some rows, with its 95 % Wilson interval."""

    successes: int
    trials: int

    @property
    def rate(self) -> float:
        return self.successes / self.trials

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.trials)

    def __str__(self) -> str:
        lo, hi = self.interval
        return f"{self.rate:.2f} ({self.successes}/{self.trials}) [{lo:.2f}, {hi:.2f}]"


def coefficient_of_variation(values: Sequence[float]) -> float | None:
    """Population standard deviation / mean; ``None`` for fewer than 2 values or mean 0."""
    if len(values) < 2:
        return None
    mean = sum(values) / len(values)
    if mean == 0:
        return None
    return math.sqrt(sum((v - mean) ** 2 for v in values) / len(values)) / mean


def _fmt(rate: Rate | None) -> str:
    return MISSING if rate is None else str(rate)


# ------------------------------------------------------------------------ aggregation
def _pool(rows: Iterable[Row]) -> Rate | None:
    s = n = 0
    for r in rows:
        s, n = s + r.successes, n + r.trials
    return Rate(s, n) if n else None


def _rows(cells: Iterable[RunResults], policy: str, split: str | None = None) -> list[Row]:
    return [
        r
        for c in cells
        for r in c.rows
        if r.policy == policy
        and r.variant == c.layout  # the run's own layout (None: the task's)
        and r.masked is None
        and (split is None or r.split == split)
    ]


def _blind(cells: Sequence[RunResults], split: str | None = None) -> Rate | None:
    # Blind replay does not depend on the model: every cell of a (task, level, seed) ran
    # the same replay, so it is counted once, from the first cell (by model name).
    first: dict[tuple, RunResults] = {}
    for c in sorted(cells, key=lambda c: (c.label, str(c.path))):
        first.setdefault((c.task_name, c.level, c.seed), c)
    return _pool(_rows(first.values(), "blind", split))


def display_name(model: str) -> str:
    """A model's column name: its registry entry's (the paper's), else the label as is."""
    return model_class(model).display_name if model in model_names() else model


def _order(names: Iterable[str], order: Sequence[str]) -> list[str]:
    def key(name: str):
        base = name.split(" (")[0]  # "x (pretrained: ...)", "pick_soup (shuffled)"
        return (order.index(base) if base in order else len(order), name)

    return sorted(set(names), key=key)


@dataclass
class ResultTable:
    """One table: a title, its column names, and rows of printed cells."""

    title: str
    columns: list[str]
    rows: list[list[str]]
    notes: list[str] = field(default_factory=list)
    values: dict = field(
        default_factory=dict
    )  # {(row, column): Rate | float | None} for plots and tests


def _paper(d: dict, row: str, model: str) -> str:
    v = d.get(row, {}).get(model.split(" (pretrained")[0])
    return "—" if v is None else f"{v:.2f}"


def _paper_line(d: dict, row: str, models: Sequence[str]) -> str:
    parts = [
        f"{display_name(m)} {_paper(d, row, m)}"
        for m in models
        if _paper(d, row, m) != "—"
    ]
    return " · ".join(parts) if parts else "—"


def _grouped_table(
    cells: Sequence[RunResults],
    title: str,
    column: str,
    groups: Sequence[str],
    group_of: Callable[[RunResults], str],
    paper: dict,
) -> tuple[ResultTable, list[str]]:
    """One row per group (a task, a level): each model's pooled rate, its untrained row,
    the blind replay and the paper's line; returns the table and the model columns."""
    models = _order((c.label for c in cells), model_names())
    table = ResultTable(
        title, [column, *models, "blind", "paper (RoboVerse, orientation only)"], []
    )
    for group in groups:
        of_group = [c for c in cells if group_of(c) == group]
        row, untrained = [group], ["↳ untrained"]
        for m in models:
            mine = [c for c in of_group if c.label == m]
            rate = _pool(_rows(mine, "trained"))
            table.values[(group, m)] = rate
            row.append(_fmt(rate))
            untrained.append(_fmt(_pool(_rows(mine, "untrained"))))
        blind = table.values[(group, "blind")] = _blind(of_group)
        row += [_fmt(blind), _paper_line(paper, group, models)]
        table.rows += [row, untrained + ["", ""]]
    return table, models


def cross_task(cells: Sequence[RunResults]) -> ResultTable:
    tasks = _order((c.task_name for c in cells), TASK_ORDER)
    table, models = _grouped_table(
        cells,
        "Cross-task (Table 1): each task pooled over levels, splits and seeds",
        "task",
        tasks,
        lambda c: c.task_name,
        PAPER_CROSS_TASK,
    )
    for task in tasks:
        levels_of = {
            m: sorted({c.level for c in cells if c.task_name == task and c.label == m})
            for m in models
        }
        ran = {m: lv for m, lv in levels_of.items() if lv}
        if len({tuple(lv) for lv in ran.values()}) > 1:
            table.notes.append(
                f"{task}: the models cover different levels, so their rates pool different cells: "
                + "; ".join(f"{m}: {', '.join(lv)}" for m, lv in ran.items())
            )
    mean_row = ["mean over tasks"]
    for m in models:
        rates = [table.values[(t, m)] for t in tasks]
        if any(r is None for r in rates):
            mean_row.append(MISSING + " (not every task ran)")
        else:
            mean_row.append(f"{sum(r.rate for r in rates) / len(rates):.2f}")
    # the paper's average is over its own six tasks: shown only beside those
    paper_mean = _paper_line(PAPER_CROSS_TASK, "average", models)
    table.rows.append(mean_row + ["", paper_mean if set(tasks) <= set(TASK_ORDER) else "—"])
    table.notes.append("mean over tasks: the unweighted mean of the task rates (no interval).")
    return table


def cross_level(cells: Sequence[RunResults]) -> ResultTable:
    table, models = _grouped_table(
        cells,
        "Cross-level (Table S3): each level pooled over tasks, splits and seeds",
        "level",
        sorted({c.level for c in cells}),
        lambda c: c.level,
        PAPER_CROSS_LEVEL,
    )
    tasks_of = {m: sorted({c.task_name for c in cells if c.label == m}) for m in models}
    if len({tuple(t) for t in tasks_of.values()}) > 1:
        table.notes.append(
            "the models ran different task sets, so their level rates pool different tasks: "
            + "; ".join(f"{m}: {', '.join(t)}" for m, t in tasks_of.items())
        )
    return table


def dispersion(
    task_table: ResultTable, level_table: ResultTable, cells: Sequence[RunResults]
) -> ResultTable:
    models = _order((c.label for c in cells), model_names())
    table = ResultTable(
        "Relative dispersion (Table S4): coefficient of variation = population std / mean",
        ["across", *models, "paper (RoboVerse, orientation only)"],
        [],
    )
    for name, source, paper_row in (
        ("tasks", task_table, "cross_task"),
        ("levels", level_table, "cross_level"),
    ):
        keys = sorted({k[0] for k in source.values})
        row = [name]
        for m in models:
            rates = [source.values.get((k, m)) for k in keys]
            if any(r is None for r in rates):
                cov, text = None, MISSING + " (a cell is missing)"
            else:
                cov = coefficient_of_variation([r.rate for r in rates])
                text = (
                    "n/a (fewer than 2 values or mean 0)"
                    if cov is None
                    else f"{100 * cov:.1f} % (of {len(rates)})"
                )
            table.values[(name, m)] = cov
            row.append(text)
        line = " · ".join(
            f"{display_name(m)} {PAPER_DISPERSION[paper_row][m]:.2f} %"
            for m in models
            if m in PAPER_DISPERSION[paper_row]
        )
        table.rows.append(row + [line or "—"])
    table.notes.append(
        "The paper does not define its relative dispersion; this is the coefficient of variation "
        "(population standard deviation over mean) of the rates in the cross-task / cross-level "
        "table. The paper's printed values do not follow from its Table 1 under this definition "
        "(DIPOLE's Table 1 rates give 47 %, it prints 30 %)."
    )
    return table


def _unimodal(label: str) -> bool:
    return label.startswith(("rgb_", "pc_"))


def emergence(cells: Sequence[RunResults], threshold: float) -> ResultTable:
    unimodal = _order((c.label for c in cells if _unimodal(c.label)), model_names())
    settings = sorted({(c.task_name, c.level) for c in cells})
    table = ResultTable(
        f"Emergence (Table S5): settings where every single-modality model that ran is at or below {threshold:.2f}",
        ["setting", *unimodal, "dipole", "blind", "paper (RoboVerse, orientation only)"],
        [],
    )
    considered = 0
    for task, level in settings:
        here = [c for c in cells if (c.task_name, c.level) == (task, level)]
        rates = {m: _pool(_rows([c for c in here if c.label == m], "trained")) for m in unimodal}
        present = [r for r in rates.values() if r is not None]
        if not present:
            continue
        considered += 1
        if any(r.rate > threshold for r in present):
            continue
        dipole = _pool(_rows([c for c in here if c.label == "dipole"], "trained"))
        table.values[((task, level), "dipole")] = dipole
        paper = PAPER_EMERGENCE.get((task, level))
        line = (
            " · ".join(f"{display_name(m)} {v:.2f}" for m, v in paper.items())
            if paper
            else "—"
        )
        table.rows.append(
            [
                f"{task} {level}",
                *[_fmt(rates[m]) for m in unimodal],
                _fmt(dipole),
                _fmt(_blind(here)),
                line,
            ]
        )
    table.notes.append(
        f"{len(table.rows)} of {considered} settings with a single-modality result qualify "
        f"(threshold {threshold:.2f} on the pooled IID + OOD rate; a model that did not run a "
        "setting is shown missing and does not count)."
    )
    return table


def ablation(cells: Sequence[RunResults], task: str) -> ResultTable:
    of_task = [c for c in cells if c.task_name == task]
    levels = sorted({c.level for c in of_task})
    columns = [(lv, sp) for lv in levels for sp in SPLITS]
    extra = [
        m
        for m in _order((c.label for c in of_task), model_names())
        if m not in ABLATION_ROWS and m.startswith("dipole")
    ]
    models = [*ABLATION_ROWS, *extra]
    paper_cols = " · ".join(f"{lv} {sp.upper()}" for lv, sp in columns)
    table = ResultTable(
        f"Ablation (Table 2 layout): {task}",
        [
            "model",
            *[f"{lv} {sp.upper()}" for lv, sp in columns],
            f"paper CloseBox ({paper_cols})" if task == "close_box" else "paper",
        ],
        [],
    )
    for m in models:
        mine = [c for c in of_task if c.label == m]
        row, untrained = [m], [f"↳ {m} untrained"]
        for lv, sp in columns:
            at = [c for c in mine if c.level == lv]
            rate = _pool(_rows(at, "trained", sp))
            table.values[(m, (lv, sp))] = rate
            row.append(_fmt(rate))
            untrained.append(_fmt(_pool(_rows(at, "untrained", sp))))
        paper = PAPER_ABLATION.get(m, {}) if task == "close_box" else {}
        row.append(" / ".join(f"{paper[c]:.2f}" for c in columns if c in paper) or "—")
        table.rows += [row, untrained + [""]]
    blind = ["blind replay"]
    for lv, sp in columns:
        blind.append(_fmt(_blind([c for c in of_task if c.level == lv], sp)))
    table.rows.append(blind + [""])
    return table


def metaworld_dp3(cells: Sequence[RunResults]) -> ResultTable:
    """MetaWorld tasks at L0 IID (DP3's protocol has no OOD split) beside DP3's published
    per-task success (:data:`~dipole_trl.experiments.paper.DP3_METAWORLD`)."""
    mw = [c for c in cells if c.task_name.startswith("metaworld/") and c.level == "L0"]
    models = _order((c.label for c in mw), model_names())
    table = ResultTable(
        "MetaWorld at L0, IID, beside DP3's published per-task success",
        [
            "task",
            "DP3 group",
            *models,
            "blind",
            "DP3 published",
            "Diffusion Policy published",
        ],
        [],
    )
    for task in sorted({c.task_name for c in mw}):
        of_task = [c for c in mw if c.task_name == task]
        ref = DP3_METAWORLD.get(task)
        row, untrained = [task, ref[0] if ref else "—"], ["↳ untrained", ""]
        for m in models:
            mine = [c for c in of_task if c.label == m]
            rate = table.values[(task, m)] = _pool(_rows(mine, "trained", "iid"))
            row.append(_fmt(rate))
            untrained.append(_fmt(_pool(_rows(mine, "untrained", "iid"))))
        blind = table.values[(task, "blind")] = _blind(of_task, "iid")
        published = (
            [f"{ref[1] / 100:.2f} ± {ref[2] / 100:.2f}", f"{ref[3] / 100:.2f} ± {ref[4] / 100:.2f}"]
            if ref
            else ["—", "—"]
        )
        table.rows += [row + [_fmt(blind), *published], untrained + ["", "", ""]]
    table.notes.append(
        "Published: DP3 paper (arXiv 2403.03954) Table XVIII, 10 demonstrations, mean ± std over "
        "3 seeds of each seed's mean of its 5 best evaluations (20 episodes every 200 of 1,000 "
        "epochs). Ours: one seed, the final EMA checkpoint evaluated once, on this library's "
        "L0 placement pools and camera: a different protocol, shown for orientation."
    )
    return table


def build_tables(cells: Sequence[RunResults], *, threshold: float = 0.01) -> list[ResultTable]:
    """All tables of the module docstring from consistent cells."""
    if not cells:
        raise ValueError("no readable results.json: nothing to tabulate")
    check_consistent(cells)
    tasks = cross_task(cells)
    levels = cross_level(cells)
    out = [tasks, levels, dispersion(tasks, levels, cells), emergence(cells, threshold)]
    if any(c.task_name.startswith("metaworld/") for c in cells):
        out.append(metaworld_dp3(cells))
    for task in _order((c.task_name for c in cells), TASK_ORDER):
        if any(c.label in ABLATION_ROWS[1:5] for c in cells if c.task_name == task):
            out.append(ablation(cells, task))
    return out


# ---------------------------------------------------------------------------- output
def _markdown(table: ResultTable) -> str:
    lines = [
        f"### {table.title}",
        "",
        "| " + " | ".join(table.columns) + " |",
        "|" + "---|" * len(table.columns),
    ]
    for row in table.rows:
        lines.append("| " + " | ".join(row) + " |")
    for note in table.notes:
        lines += ["", f"*{note}*"]
    return "\n".join(lines)


def _versions(cells: Sequence[RunResults]) -> str:
    """``"2"`` where every cell has one version, else per task and level, e.g.
    ``"2 (close_box L0), 4 (pick_soup L0), 5 (pick_soup L1)"``."""
    by_cell = {(c.task_name, c.level): c.benchmark_version for c in cells}
    if len(set(map(str, by_cell.values()))) == 1:
        return str(next(iter(by_cell.values())))
    return ", ".join(f"{v} ({t} {lvl})" for (t, lvl), v in sorted(by_cell.items()))


def render_markdown(
    tables: Sequence[ResultTable],
    cells: Sequence[RunResults],
    skipped: Sequence[tuple[Path, str]],
    *,
    command: str = "",
    plot: str | None = None,
) -> str:
    """The output document: provenance, definitions, the tables, the skipped files."""
    head = [
        "# Experiment tables",
        "",
        f"Generated from {len(cells)} `results.json` cells"
        + (f" by `{command}`" if command else "")
        + f"; benchmark_version {_versions(cells)}, preset `{cells[0].preset}`.",
        "Each entry: success rate (successes/trials) [95 % Wilson interval], pooled over the "
        "rows it covers (rows with a zero-shot variant or a masked modality are left out). "
        "`missing`: no result covers the cell (never read as 0). Blind replay does not depend "
        "on the model and is counted once per (task, level, seed). The paper's numbers come "
        "from another simulator (RoboVerse): for orientation, not comparison.",
    ]
    if plot:
        head += ["", f"![tables]({plot})"]
    body = [_markdown(t) for t in tables]
    tail = ["### Skipped results.json (re-run by the grid)", ""]
    tail += [f"- {why}" for _, why in skipped] or ["none"]
    return "\n\n".join(["\n".join(head), *body, "\n".join(tail)]) + "\n"


def plot_tables(tables: Sequence[ResultTable], path: str | os.PathLike) -> Path:
    """Grouped bars with Wilson error bars for the cross-task and cross-level tables (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = tables[:2]
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 4.2), squeeze=False)
    for ax, table in zip(axes[0], panels):
        rows = list(dict.fromkeys(k[0] for k in table.values))
        models = [
            c for c in table.columns[1:] if c != "blind" and any(k[1] == c for k in table.values)
        ]
        width = 0.8 / max(1, len(models))
        for i, r in enumerate(rows):
            blind = table.values.get((r, "blind"))
            if blind is not None:
                ax.hlines(
                    blind.rate,
                    i - 0.45,
                    i + 0.45,
                    colors="k",
                    linestyles="--",
                    lw=1,
                    label="blind replay" if i == 0 else None,
                )
        for j, m in enumerate(models):
            labelled = False
            for i, r in enumerate(rows):
                rate = table.values.get((r, m))
                x = i + (j - (len(models) - 1) / 2) * width
                if rate is None:
                    ax.text(x, 0.02, "missing", rotation=90, ha="center", va="bottom", fontsize=7)
                    continue
                lo, hi = rate.interval
                ax.bar(x, rate.rate, width, color=f"C{j}", label=None if labelled else m)
                labelled = True
                ax.errorbar(
                    x,
                    rate.rate,
                    yerr=[[max(0.0, rate.rate - lo)], [max(0.0, hi - rate.rate)]],
                    color="k",
                    capsize=2,
                    lw=0.8,
                )
        ax.set_xticks(range(len(rows)), rows)
        ax.set_ylim(0, 1)
        ax.set_ylabel("success rate (95 % Wilson)")
        ax.set_title(table.title.split(":")[0])
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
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
