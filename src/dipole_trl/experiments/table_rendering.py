"""The tables as a Markdown document and a PNG plot.

What is where:

- :func:`render_markdown`: the document: provenance (cells, command, benchmark
  versions, preset), what an entry means, every table with its notes, the files skipped;
- :func:`plot_tables`: the cross-task and cross-level tables as grouped bars with their
  intervals, blind replay as a dashed line.

The tables come from :func:`~dipole_trl.experiments.table_builders.build_tables`;
:mod:`dipole_trl.experiments.tables` is the command that writes both files.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from dipole_trl.atomic import write_atomic
from dipole_trl.experiments.rates import SeedsRate
from dipole_trl.experiments.table_entries import ResultTable
from dipole_trl.results_schema import RunResults

__all__ = ["render_markdown", "plot_tables"]

#: The sentence the document adds where an entry pools several training seeds.
SEEDS_SENTENCE = (
    "Where a setting ran several training seeds, its entry reads "
    "`mean (seeds a/b/c: successes/trials of each) [lo, hi]`: the mean of the seeds' rates "
    "and a 95 % interval that includes the seed-to-seed spread (the Wilson interval of all "
    "the trials and the t-interval of the seeds' rates, added in quadrature: "
    "`dipole_trl.experiments.rates`). The seeds of one setting pooled so differ in nothing "
    "else (the command refuses them otherwise)."
)


def _pools_seeds(tables: Sequence[ResultTable]) -> bool:
    return any(isinstance(v, SeedsRate) for t in tables for v in t.values.values())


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
    if _pools_seeds(tables):
        head.append(SEEDS_SENTENCE)
    if plot:
        head += ["", f"![tables]({plot})"]
    body = [_markdown(t) for t in tables]
    tail = ["### Skipped results.json (re-run by the grid)", ""]
    tail += [f"- {why}" for _, why in skipped] or ["none"]
    return "\n\n".join(["\n".join(head), *body, "\n".join(tail)]) + "\n"


def plot_tables(tables: Sequence[ResultTable], path: str | os.PathLike) -> Path:
    """Grouped bars with 95 % error bars for the cross-task and cross-level tables (PNG):
    the Wilson interval of one seed's entries, :class:`~dipole_trl.experiments.rates.SeedsRate`'s
    interval of several seeds'."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels, seeds = tables[:2], _pools_seeds(tables[:2])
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
        ax.set_ylabel(f"success rate (95 % {'interval' if seeds else 'Wilson'})")
        ax.set_title(table.title.split(":")[0])
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)
    return path
