"""Success against training steps: the rows of checkpoints evaluated along one run, as one
table and one plot.

Usage::

    python -m dipole_trl.experiments.steps DIR [DIR ...] --out FILE.md [--plot FILE.png]

Every ``results.json`` below the directories is a point: a finished cell (its
``train.steps``) or an intermediate checkpoint evaluated by
``recipes/evaluate_checkpoint.py`` (which records the checkpoint's step the same way). The
points are grouped by model, task, level and split; the unmasked trained rows of the
seeds at one step are pooled as the tables pool seeds
(:func:`~dipole_trl.experiments.rates.pool_seeds`: one seed's Wilson interval, several
seeds' mean with the seed spread). A file without ``train.steps`` is named and skipped.

It is the budget question of the dropout study: does DIPOLE's gap to
``dipole_no_dropout`` close when both train longer? Both models on one plot, IID solid,
OOD dashed, 95 % intervals as bars.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from dipole_trl.atomic import write_atomic, write_text_atomic
from dipole_trl.experiments.rates import pool_seeds
from dipole_trl.results_schema import ResultsError, read_run_results

__all__ = ["collect_points", "to_markdown", "plot", "main"]


def collect_points(roots: Sequence[str | Path]) -> tuple[dict, list[tuple[Path, str]]]:
    """``({(model, task, level, split): {steps: {seed: (successes, trials)}}}, skipped)``.

    Raises:
        ValueError: two files give the same model, task, level, seed and step.
    """
    points: dict[tuple, dict[int, dict[int, tuple[int, int]]]] = {}
    skipped: list[tuple[Path, str]] = []
    seen: dict[tuple, Path] = {}
    for path in sorted(p for r in map(Path, roots) for p in r.rglob("results.json")):
        try:
            cell = read_run_results(path)
        except ResultsError as err:
            skipped.append((path, str(err)))
            continue
        steps = (json.loads(path.read_text()).get("train") or {}).get("steps")
        if not isinstance(steps, int):
            skipped.append((path, "no train.steps: not a point of a curve"))
            continue
        key = (cell.label, cell.task_name, cell.level, cell.seed, steps)
        if key in seen:
            raise ValueError(f"two results for {key}: {seen[key]} and {path}")
        seen[key] = path
        for row in cell.rows:
            if row.policy != "trained" or row.masked not in (None, "none"):
                continue
            group = points.setdefault((cell.label, cell.task_name, cell.level, row.split), {})
            s, n = group.setdefault(steps, {}).get(cell.seed, (0, 0))
            group[steps][cell.seed] = (s + row.successes, n + row.trials)
    return points, skipped


def to_markdown(points: dict) -> str:
    lines = ["| model | task | level | split | steps | success [95 % interval] |", "|---" * 6 + "|"]
    for (model, task, level, split), by_step in sorted(points.items()):
        for steps, seeds in sorted(by_step.items()):
            lines.append(
                f"| `{model}` | {task} | {level} | {split} | {steps} | {pool_seeds(seeds)} |"
            )
    return "\n".join(lines)


def plot(points: dict, path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    models = sorted({k[0] for k in points})
    for (model, task, level, split), by_step in sorted(points.items()):
        xs = sorted(by_step)
        rates = [pool_seeds(by_step[x]) for x in xs]
        ys = [r.rate for r in rates]
        err = [[y - r.interval[0] for y, r in zip(ys, rates)],
               [r.interval[1] - y for y, r in zip(ys, rates)]]  # fmt: skip
        ax.errorbar(
            xs, ys, yerr=err, fmt="-o" if split == "iid" else "--s", capsize=3, ms=4,
            color=f"C{models.index(model)}", label=f"{model} {task} {level} {split}",
        )  # fmt: skip
    ax.set_xlabel("training steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7)
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=120))
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.experiments.steps", description=__doc__.split("\n")[0]
    )
    parser.add_argument("dirs", nargs="+")
    parser.add_argument("--out", required=True, help="Markdown table")
    parser.add_argument("--plot", help="PNG")
    args = parser.parse_args(argv)
    try:
        points, skipped = collect_points(args.dirs)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for path, why in skipped:
        print(f"skipped {path}: {why}", file=sys.stderr)
    if not points:
        print(f"error: no results.json with train.steps under {args.dirs}", file=sys.stderr)
        return 2
    write_text_atomic(args.out, to_markdown(points) + "\n")
    if args.plot:
        plot(points, args.plot)
    print(to_markdown(points))
    return 0


if __name__ == "__main__":
    sys.exit(main())
