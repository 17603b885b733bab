"""What one entry of a table covers, and the table it sits in.

What is where:

- :func:`own_rows`: a run's own rows of a policy (``masked`` null, ``variant`` null or
  the layout the run trained on), each with its cell's training seed;
- :func:`pool_rows`: those rows as one entry, each seed's rows summed and the seeds
  pooled (:func:`~dipole_trl.experiments.rates.pool_seeds`: a
  :class:`~dipole_trl.experiments.rates.Rate` for one seed, a
  :class:`~dipole_trl.experiments.rates.SeedsRate` for several);
- :func:`blind_rate`: blind replay, counted once per (task, level, seed);
- :func:`uneven_seeds`: the notes for models whose settings ran different seeds;
- :func:`display_name`, :func:`ordered`: column names and their order;
- :class:`ResultTable`, :func:`entry_text`, :data:`MISSING`: a table and its printed cells.

:mod:`dipole_trl.experiments.table_builders` builds the paper's tables from these.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from dipole_trl.experiments.rates import Rate, SeedsRate, pool_seeds
from dipole_trl.configs.encoders import model_class, model_names
from dipole_trl.results_schema import Row, RunResults

__all__ = [
    "MISSING",
    "ResultTable",
    "entry_text",
    "own_rows",
    "pool_rows",
    "blind_rate",
    "uneven_seeds",
    "display_name",
    "ordered",
]

#: An entry no result covers (never read as 0).
MISSING = "missing"


def entry_text(rate: Rate | SeedsRate | None) -> str:
    """An entry as printed: the rate, its counts and interval, or :data:`MISSING`."""
    return MISSING if rate is None else str(rate)


def pool_rows(rows: Iterable[tuple[int, Row]]) -> Rate | SeedsRate | None:
    """``(seed, row)`` pairs as one entry: each seed's rows summed, the seeds pooled."""
    counts: dict[int, tuple[int, int]] = {}
    for seed, r in rows:
        s, n = counts.get(seed, (0, 0))
        counts[seed] = (s + r.successes, n + r.trials)
    return pool_seeds(counts)


def own_rows(
    cells: Iterable[RunResults], policy: str, split: str | None = None
) -> list[tuple[int, Row]]:
    """The cells' own rows of ``policy`` (and ``split``), each with its cell's seed."""
    return [
        (c.seed, r)
        for c in cells
        for r in c.rows
        if r.policy == policy
        and r.variant == c.layout  # the run's own layout (None: the task's)
        and r.masked is None
        and (split is None or r.split == split)
    ]


def blind_rate(cells: Sequence[RunResults], split: str | None = None) -> Rate | SeedsRate | None:
    """The blind replay's entry over ``cells`` (and ``split``)."""
    # Blind replay does not depend on the model: every cell of a (task, level, seed) ran
    # the same replay, so it is counted once, from the first cell (by model name).
    first: dict[tuple, RunResults] = {}
    for c in sorted(cells, key=lambda c: (c.label, str(c.path))):
        first.setdefault((c.task_name, c.level, c.seed), c)
    return pool_rows(own_rows(first.values(), "blind", split))


def uneven_seeds(cells: Sequence[RunResults]) -> list[str]:
    """One note per model whose settings (task, level) ran different sets of seeds: a
    seed's rate, pooled over settings, then covers different cells."""
    notes = []
    for m in ordered((c.label for c in cells), model_names()):
        seeds: dict[str, set[int]] = {}
        for c in cells:
            if c.label == m:
                seeds.setdefault(f"{c.task_name} {c.level}", set()).add(c.seed)
        if len({tuple(sorted(s)) for s in seeds.values()}) > 1:
            notes.append(
                f"{m}: its settings ran different seeds, so a seed's rate pools different "
                "cells: " + "; ".join(
                    f"{k}: {', '.join(map(str, sorted(s)))}" for k, s in sorted(seeds.items())
                )
            )
    return notes


def display_name(model: str) -> str:
    """A model's column name: its registry entry's (the paper's), else the label as is."""
    return model_class(model).display_name if model in model_names() else model


def ordered(names: Iterable[str], order: Sequence[str]) -> list[str]:
    """The distinct ``names`` in ``order`` (by base name), the others after them by name."""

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
    )  # {(row, column): Rate | SeedsRate | float | None} for plots and tests
