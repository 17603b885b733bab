"""The offline signal of a fused model's training, without a rollout: held-out denoising
loss with the full input and with each modality masked, at every kept checkpoint, and the
encoders' gradient-norm ratio over the same steps.

Usage::

    python -m dipole_trl.experiments.offline_signal RUN [RUN ...] --data-dir DIR \\
        --json FILE.json [--out FILE.md] [--plot FILE.png] [--held-out-seed 1000] \\
        [--episodes 20] [--windows 256]

Each ``RUN`` is a training run's ``--out`` (its ``config.json``, its periodic
``checkpoints/step_*.pt``, its ``logs/train/scalars/grad_norm/*.csv``) or a directory of
them (every ``config.json`` below it). For each run:

* **held-out demonstrations**: ``--episodes`` expert episodes of the run's scene (task,
  level, variant, image size, points) from the demonstration stream ``--held-out-seed``
  (:func:`~dipole_trl.data.demos.ensure_demonstrations`, generated once into ``--data-dir``): the
  same distribution as the run's own demonstrations, episodes it never trained on. A run
  whose own seed is ``--held-out-seed`` is refused;
* **per checkpoint**, its EMA weights (what the rollouts evaluate) on ``--windows``
  held-out windows: ``loss`` with the full input, ``loss_rgb_masked`` and
  ``loss_point_cloud_masked`` with that feature zeroed, as at evaluation
  (:class:`~dipole_trl.train.validation.OfflineValidation`, with its fixed noise and
  diffusion steps: the figures move with the weights only);
* **the gradient-norm ratio** ``point_encoder / rgb_encoder`` (paper Eq. 1), the mean of
  each part's logged norms over the steps since the previous checkpoint
  (:func:`~dipole_trl.experiments.grad_norms.read_grad_norms`).

Rows already in ``--json`` (same run directory and step) are kept, not recomputed, so the
command resumes where it stopped, and checkpoints a later session no longer holds stay in
the table. The question it answers (issue: where does modality dropout help): does
dropout leave the full input under-fitted (``loss`` above ``dipole_no_dropout``'s while the
masked losses are below), and does that gap close with steps or with ``To = 3``?
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from dipole_trl.atomic import write_json_atomic, write_text_atomic

__all__ = ["FIGURES", "collect_run", "find_runs", "main", "to_markdown", "plot"]

#: the held-out figures, in table order
FIGURES = ("loss", "loss_rgb_masked", "loss_point_cloud_masked")
FORMAT = "dipole_trl.offline_signal"


def find_runs(paths: Sequence[str | Path]) -> list[Path]:
    """The run directories named by ``paths``: each a run (its ``config.json``) or a
    directory of runs; sorted, without repeats."""
    runs: set[Path] = set()
    for p in map(Path, paths):
        if (p / "config.json").is_file():
            runs.add(p.resolve())
        elif p.is_dir():
            runs |= {c.parent.resolve() for c in p.rglob("config.json")}
        else:
            raise FileNotFoundError(f"{p}: neither a run (config.json) nor a directory")
    return sorted(runs)


def _checkpoints(run: Path) -> list[tuple[int, Path]]:
    out = []
    for path in sorted((run / "checkpoints").glob("step_*.pt")):
        try:
            out.append((int(path.stem.split("_")[1]), path))
        except (IndexError, ValueError):
            continue
    return out


def _grad_ratio(series: dict, start: int, stop: int) -> float | None:
    """``point_encoder / rgb_encoder`` of the mean logged norms over steps in (start, stop]."""

    def mean(part: str) -> float | None:
        values = [v for s, v in series.get(part, []) if start < s <= stop]
        return sum(values) / len(values) if values else None

    rgb, points = mean("rgb_encoder"), mean("point_encoder")
    if rgb is None or points is None:
        return None
    return points / rgb if rgb > 0 else math.inf


def collect_run(
    run: Path,
    *,
    data_dir: str | Path,
    held_out_seed: int,
    episodes: int,
    windows: int,
    done: dict[tuple[str, int], dict],
    label: str,
) -> Iterator[dict]:
    """The new rows of one run (module docstring), one per checkpoint not in ``done``
    (keyed by ``(label, step)``), yielded as each is computed."""
    from dipole_trl.checkpoint import load_policy
    from dipole_trl.data.demos import ensure_demonstrations
    from dipole_trl.experiments.grad_norms import read_grad_norms
    from dipole_trl.train.validation import OfflineValidation

    config = json.loads((run / "config.json").read_text())
    policy_cfg = config.get("policy", {})
    if config.get("seed") == held_out_seed:
        raise ValueError(
            f"{run}: --held-out-seed {held_out_seed} is the run's own seed: its demonstrations "
            "are the run's training episodes; choose another"
        )
    checkpoints = _checkpoints(run)
    todo = [(s, p) for s, p in checkpoints if (label, s) not in done]
    if todo:
        root = ensure_demonstrations(
            data_dir, config["task"], config["level"], episodes,
            image_size=policy_cfg.get("image_size"), num_points=policy_cfg.get("num_points"),
            seed=held_out_seed, variant=config.get("variant"), progress=False,
        )  # fmt: skip
        series = read_grad_norms(run)
        previous = {s: q for (s, _), (q, _) in zip(checkpoints[1:], checkpoints)}
        validation = None
        for step, path in todo:
            policy = load_policy(path, ema=True)
            if validation is None:
                validation = OfflineValidation(
                    root, policy.config, list(range(episodes)), windows=windows, sample=False
                )
            figures = validation(policy)
            print(json.dumps({"run": label, "step": step, "loss": figures["loss"]}), flush=True)
            yield {
                "run": label,
                "model": policy.config.model,
                "seed": config.get("seed"),
                "n_obs_steps": policy.config.n_obs_steps,
                "dropout_p": policy_cfg.get("dropout_p"),
                "step": step,
                **{f: figures.get(f) for f in FIGURES},
                "point_over_rgb": _grad_ratio(series, previous.get(step, 0), step),
                "windows": validation.num_windows,
                "held_out": {"seed": held_out_seed, "episodes": episodes},
            }


def _fmt(x: Any) -> str:
    return "-" if x is None else f"{x:.4g}"


def to_markdown(rows: Sequence[dict]) -> str:
    """One line per (run, checkpoint), runs in name order."""
    lines = [
        "| run | model | To | seed | step | loss | loss, RGB masked | loss, points masked "
        "| point / RGB grad norm |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["run"], r["step"])):
        lines.append(
            f"| `{r['run']}` | `{r['model']}` | {r['n_obs_steps']} | {r['seed']} | {r['step']} | "
            + " | ".join(_fmt(r[f]) for f in (*FIGURES, "point_over_rgb"))
            + " |"
        )
    return "\n".join(lines)


def plot(rows: Sequence[dict], path: str | Path) -> None:
    """Held-out loss against steps: one colour per run, line style per masking."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dipole_trl.atomic import write_atomic

    fig, ax = plt.subplots(figsize=(7, 4.2))
    styles = {"loss": "-", "loss_rgb_masked": "--", "loss_point_cloud_masked": ":"}
    for i, run in enumerate(sorted({r["run"] for r in rows})):
        mine = sorted((r for r in rows if r["run"] == run), key=lambda r: r["step"])
        for figure, style in styles.items():
            kept = [(r["step"], r[figure]) for r in mine if r[figure] is not None]
            if kept:
                label = run if figure == "loss" else None
                ax.plot(*zip(*kept), style, color=f"C{i}", marker="o", ms=3, label=label)
    ax.set_xlabel("training step")
    ax.set_ylabel("held-out denoising loss (EMA weights)")
    ax.set_yscale("log")
    ax.set_title("full input (solid), RGB masked (dashed), points masked (dotted)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=120))
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.experiments.offline_signal", description=__doc__.split("\n")[0]
    )
    parser.add_argument("runs", nargs="+", help="run directories, or directories of runs")
    parser.add_argument("--data-dir", required=True, help="where held-out demonstrations go")
    parser.add_argument("--json", required=True, help="rows (read first: kept rows resume)")
    parser.add_argument("--out", help="Markdown table")
    parser.add_argument("--plot", help="PNG of the loss against steps")
    parser.add_argument("--held-out-seed", type=int, default=1000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--windows", type=int, default=256)
    args = parser.parse_args(argv)
    store = Path(args.json)
    rows: list[dict] = []
    if store.is_file():
        data = json.loads(store.read_text())
        if data.get("format") != FORMAT:
            print(f"error: {store}: format is {data.get('format')!r}, expected {FORMAT!r}",
                  file=sys.stderr)  # fmt: skip
            return 2
        rows = data["rows"]
    done = {(r["run"], r["step"]): r for r in rows}
    runs = find_runs(args.runs)
    base = Path.cwd().resolve()
    for run in runs:
        label = str(run.relative_to(base)) if run.is_relative_to(base) else str(run)
        for row in collect_run(
            run, data_dir=args.data_dir, held_out_seed=args.held_out_seed,
            episodes=args.episodes, windows=args.windows, done=done, label=label,
        ):  # fmt: skip
            done[(row["run"], row["step"])] = row  # kept at once: a stop loses one checkpoint
            ordered = sorted(done.values(), key=lambda r: (r["run"], r["step"]))
            write_json_atomic(store, {"format": FORMAT, "rows": ordered})
    rows = sorted(done.values(), key=lambda r: (r["run"], r["step"]))
    if args.out:
        write_text_atomic(args.out, to_markdown(rows) + "\n")
    if args.plot:
        plot(rows, args.plot)
    print(to_markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
