"""The paper's comparison tables, built from a grid's cells (no file is read or written here).

What is where:

- :func:`cross_task` (Table 1), :func:`cross_level` (Table S3), :func:`dispersion`
  (Table S4), :func:`emergence` (Table S5), :func:`metaworld_dp3` (DP3's Table XVIII
  beside MetaWorld cells), :func:`ablation` (Table 2's layout, one per task);
- :func:`build_tables`: all of them from consistent cells (after
  :func:`~dipole_trl.experiments.results.check_consistent` and
  :func:`~dipole_trl.experiments.results.check_seeds_alike`).

Each table is a :class:`~dipole_trl.experiments.table_entries.ResultTable`; every entry
pools the run's own rows it covers (:mod:`dipole_trl.experiments.table_entries`): the
rows of one training seed summed into ``successes / trials``, one seed a
:class:`~dipole_trl.experiments.rates.Rate` (Wilson interval), several seeds a
:class:`~dipole_trl.experiments.rates.SeedsRate` (their mean, each seed's counts, an
interval that includes the seed-to-seed spread). Blind replay does not depend on the
model and is counted once per (task, level, seed). The paper's numbers
(:mod:`dipole_trl.experiments.paper`) sit in labelled columns of their own.
:mod:`dipole_trl.experiments.table_rendering` prints these tables;
:mod:`dipole_trl.experiments.tables` is the command.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from dipole_trl.experiments.paper import (
    DP3_METAWORLD,
    PAPER_ABLATION,
    PAPER_CROSS_LEVEL,
    PAPER_CROSS_TASK,
    PAPER_DISPERSION,
    PAPER_EMERGENCE,
    paper_row,
)
from dipole_trl.experiments.rates import coefficient_of_variation
from dipole_trl.experiments.results import check_consistent, check_seeds_alike
from dipole_trl.experiments.table_entries import (
    MISSING,
    ResultTable,
    blind_rate,
    display_name,
    entry_text,
    ordered,
    own_rows,
    pool_rows,
    uneven_seeds,
)
from dipole_trl.configs.encoders import model_names
from dipole_trl.results_schema import SPLITS, RunResults

__all__ = [
    "TASK_ORDER",
    "ABLATION_ROWS",
    "cross_task",
    "cross_level",
    "dispersion",
    "emergence",
    "metaworld_dp3",
    "ablation",
    "build_tables",
]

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
    models = ordered((c.label for c in cells), model_names())
    table = ResultTable(
        title, [column, *models, "blind", "paper (RoboVerse, orientation only)"], []
    )
    for group in groups:
        of_group = [c for c in cells if group_of(c) == group]
        row, untrained = [group], ["↳ untrained"]
        for m in models:
            mine = [c for c in of_group if c.label == m]
            rate = pool_rows(own_rows(mine, "trained"))
            table.values[(group, m)] = rate
            row.append(entry_text(rate))
            untrained.append(entry_text(pool_rows(own_rows(mine, "untrained"))))
        blind = table.values[(group, "blind")] = blind_rate(of_group)
        row += [entry_text(blind), _paper_line(paper, paper_row(group), models)]
        table.rows += [row, untrained + ["", ""]]
    return table, models


def cross_task(cells: Sequence[RunResults]) -> ResultTable:
    tasks = ordered((c.task_name for c in cells), TASK_ORDER)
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
    models = ordered((c.label for c in cells), model_names())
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
    unimodal = ordered((c.label for c in cells if _unimodal(c.label)), model_names())
    settings = sorted({(c.task_name, c.level) for c in cells})
    table = ResultTable(
        f"Emergence (Table S5): settings where every single-modality model that ran is at or below {threshold:.2f}",
        ["setting", *unimodal, "dipole", "blind", "paper (RoboVerse, orientation only)"],
        [],
    )
    considered = 0
    for task, level in settings:
        here = [c for c in cells if (c.task_name, c.level) == (task, level)]
        rates = {m: pool_rows(own_rows([c for c in here if c.label == m], "trained")) for m in unimodal}
        present = [r for r in rates.values() if r is not None]
        if not present:
            continue
        considered += 1
        if any(r.rate > threshold for r in present):
            continue
        dipole = pool_rows(own_rows([c for c in here if c.label == "dipole"], "trained"))
        table.values[((task, level), "dipole")] = dipole
        paper = PAPER_EMERGENCE.get((paper_row(task), level))
        line = (
            " · ".join(f"{display_name(m)} {v:.2f}" for m, v in paper.items())
            if paper
            else "—"
        )
        table.rows.append(
            [
                f"{task} {level}",
                *[entry_text(rates[m]) for m in unimodal],
                entry_text(dipole),
                entry_text(blind_rate(here)),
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
        for m in ordered((c.label for c in of_task), model_names())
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
            rate = pool_rows(own_rows(at, "trained", sp))
            table.values[(m, (lv, sp))] = rate
            row.append(entry_text(rate))
            untrained.append(entry_text(pool_rows(own_rows(at, "untrained", sp))))
        paper = PAPER_ABLATION.get(m, {}) if task == "close_box" else {}
        row.append(" / ".join(f"{paper[c]:.2f}" for c in columns if c in paper) or "—")
        table.rows += [row, untrained + [""]]
    blind = ["blind replay"]
    for lv, sp in columns:
        blind.append(entry_text(blind_rate([c for c in of_task if c.level == lv], sp)))
    table.rows.append(blind + [""])
    return table


def metaworld_dp3(cells: Sequence[RunResults]) -> ResultTable:
    """MetaWorld tasks at L0 IID (DP3's protocol has no OOD split) beside DP3's published
    per-task success (:data:`~dipole_trl.experiments.paper.DP3_METAWORLD`)."""
    mw = [c for c in cells if c.task_name.startswith("metaworld/") and c.level == "L0"]
    models = ordered((c.label for c in mw), model_names())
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
            rate = table.values[(task, m)] = pool_rows(own_rows(mine, "trained", "iid"))
            row.append(entry_text(rate))
            untrained.append(entry_text(pool_rows(own_rows(mine, "untrained", "iid"))))
        blind = table.values[(task, "blind")] = blind_rate(of_task, "iid")
        published = (
            [f"{ref[1] / 100:.2f} ± {ref[2] / 100:.2f}", f"{ref[3] / 100:.2f} ± {ref[4] / 100:.2f}"]
            if ref
            else ["—", "—"]
        )
        table.rows += [row + [entry_text(blind), *published], untrained + ["", "", ""]]
    seeds = len({c.seed for c in mw})
    ours = "one seed" if seeds == 1 else f"{seeds} seeds (the mean of their rates)"
    table.notes.append(
        "Published: DP3 paper (arXiv 2403.03954) Table XVIII, 10 demonstrations, mean ± std over "
        "3 seeds of each seed's mean of its 5 best evaluations (20 episodes every 200 of 1,000 "
        f"epochs). Ours: {ours}, the final EMA checkpoint evaluated once, on this library's "
        "L0 placement pools and camera: a different protocol, shown for orientation."
    )
    return table


def build_tables(cells: Sequence[RunResults], *, threshold: float = 0.01) -> list[ResultTable]:
    """All tables of the module docstring from consistent cells.

    Raises:
        ValueError: no cells; cells of different versions, presets, settings or precisions
            (:func:`~dipole_trl.experiments.results.check_consistent`); seeds of one setting
            whose configurations differ in more than the seed
            (:func:`~dipole_trl.experiments.results.check_seeds_alike`).
    """
    if not cells:
        raise ValueError("no readable results.json: nothing to tabulate")
    check_consistent(cells)
    check_seeds_alike(cells)
    tasks = cross_task(cells)
    levels = cross_level(cells)
    for note in uneven_seeds(cells):  # (empty when every setting ran the same seeds)
        tasks.notes.append(note)
        levels.notes.append(note)
    out = [tasks, levels, dispersion(tasks, levels, cells), emergence(cells, threshold)]
    if any(c.task_name.startswith("metaworld/") for c in cells):
        out.append(metaworld_dp3(cells))
    for task in ordered((c.task_name for c in cells), TASK_ORDER):
        if any(c.label in ABLATION_ROWS[1:5] for c in cells if c.task_name == task):
            out.append(ablation(cells, task))
    return out

