"""The benchmark's reference table: scripted-expert and blind-replay success, through the suite.

Usage::

    python -m dipole_trl.evaluation.benchmark_table --episodes 50 --out docs/benchmark.md

For every task, level and split the table holds two rows of :func:`run_suite` (policy
``None``, baselines ``expert`` and ``blind``), on exactly the episodes a training run
with the same ``--seed`` is evaluated on (the seed rule of
:mod:`dipole_trl.evaluation.suite`): the **expert** is the privileged scripted expert
(no rendering: it reads the state); the **blind baseline** replays, open loop and
without any observation, the mean of ``--episodes`` expert demonstrations of the task
and level (episodes of the demonstration stream ``--seed``, padded with their last
action to the longest one). A task where blind replay succeeds does not measure
perception. A second table runs the expert on the zero-shot variants at L0. ``--out``
rewrites the part of the file between the ``<!-- benchmark:begin -->`` /
``<!-- benchmark:end -->`` markers. ``--rows-dir DIR`` keeps each task and level's rows
in ``DIR/<task>__<level>.json`` as it finishes (atomically) and reuses the stored ones,
so that an interrupted table resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch
from tqdm import tqdm

from dipole_trl.atomic import write_json_atomic
from dipole_trl.envs.core import episode_seed_of
from dipole_trl.envs.make import TASKS, make_base_env, task_class
from dipole_trl.envs.randomization import LEVELS, SPLITS
from dipole_trl.envs.tabletop import TASK_VARIANTS, VARIANTS
from dipole_trl.evaluation.blind import mean_action_sequence
from dipole_trl.evaluation.suite import EvalCase, run_suite

__all__ = ["BEGIN", "END", "expert_demonstrations", "main", "table_rows"]

BEGIN, END = "<!-- benchmark:begin -->", "<!-- benchmark:end -->"


def expert_demonstrations(
    task: str, level: str, num: int, *, seed: int = 42, variant: str | None = None
) -> list[torch.Tensor]:
    """Actions ``[L_i, Da]`` of the successful ones of the first ``num`` episodes of the
    demonstration stream ``seed`` (IID), played by the privileged expert without rendering."""
    env = make_base_env(task, level, "iid", render=False, expert=True, variant=variant)
    out = []
    for index in range(num):
        env.reset_state(episode_seed_of(seed, index))
        taken = []
        for _ in range(env.MAX_STEPS):
            taken.append(env.expert_action())
            success, truncated = env.step_state(taken[-1])
            if success or truncated:
                break
        if success:
            out.append(torch.as_tensor(np.stack(taken)))
    env.close()
    return out


def table_rows(task: str, level: str, episodes: int, *, seed: int = 42, variants=()) -> list[dict]:
    """Expert and blind rows of a task and level (both splits), expert rows of ``variants``."""
    demos = expert_demonstrations(task, level, episodes, seed=seed)
    cases = [EvalCase(task, level, split, trials=episodes) for split in SPLITS]
    rows = run_suite(
        None,
        cases,
        seed=seed,
        baselines=["expert", "blind"],
        demonstrations=mean_action_sequence(demos),
        progress=False,
    )
    layouts = [v for v in variants if v in getattr(task_class(task), "LAYOUT_VARIANTS", ())]
    variant_cases = [EvalCase(task, "L0", "iid", v, trials=episodes) for v in variants if v not in layouts]
    rows += run_suite(None, variant_cases, seed=seed, baselines=["expert"], progress=False)
    for v in layouts:  # a layout one trains on: expert and blind rows, both splits
        demos = expert_demonstrations(task, "L0", episodes, seed=seed, variant=v)
        rows += run_suite(
            None,
            [EvalCase(task, "L0", split, v, trials=episodes) for split in SPLITS],
            seed=seed,
            baselines=["expert", "blind"],
            demonstrations=mean_action_sequence(demos),
            progress=False,
        )
    return rows


def _job(args: tuple) -> list[dict]:
    task, level, episodes, seed, variants, rows_dir = args
    stored = _stored(rows_dir, task, level, episodes, seed)
    if stored is not None:
        return stored
    torch.set_num_threads(1)
    rows = table_rows(task, level, episodes, seed=seed, variants=variants)
    if rows_dir:
        path = os.path.join(rows_dir, f"{task.replace('/', '_')}__{level}.json")
        write_json_atomic(path, {"episodes": episodes, "seed": seed, "rows": rows})
    return rows


def _stored(rows_dir: str | None, task: str, level: str, episodes: int, seed: int):
    """The rows ``--rows-dir`` holds for this task and level (``None``: none, or other
    episodes or seed)."""
    if not rows_dir:
        return None
    path = os.path.join(rows_dir, f"{task.replace('/', '_')}__{level}.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        stored = json.load(f)
    if (stored["episodes"], stored["seed"]) != (episodes, seed):
        return None
    return stored["rows"]


def _markdown(rows: list[dict], n: int, command: str, seconds: float) -> str:
    rate = {(r["task"], r["level"], r["split"], r["variant"], r["policy"]): r for r in rows}
    lines = [
        f"Produced by `{command}` in {seconds / 60:.1f} min on this project's 2-core CPU machine;",
        f"{n} episodes per cell: the evaluation episodes of a run seeded like this table (the seed",
        "rule of `dipole_trl.evaluation.suite`). Expert: the scripted privileged expert. Blind: the",
        "mean of the IID expert demonstrations of that task and level, replayed open loop without",
        "observations.",
        "",
        "| task | level | expert IID | expert OOD | blind IID | blind OOD |",
        "|---|---|---|---|---|---|",
    ]
    cells = dict.fromkeys((r["task"], r["level"]) for r in rows if r["variant"] is None)
    for task, level in cells:
        vals = [
            rate[(task, level, s, None, p)]["success_rate"]
            for p in ("expert", "blind")
            for s in SPLITS
        ]
        lines.append(f"| {task} | {level} | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
    layout_rows = [r for r in rows if r["variant"] is not None and r["policy"] == "blind"]
    if layout_rows:
        lines += ["", "Layout variants at L0 (pick tasks; each trains and evaluates on its own layout):", ""]
        lines += ["| task | variant | expert IID | expert OOD | blind IID | blind OOD |"]
        lines += ["|---|---|---|---|---|---|"]
        for task, v in dict.fromkeys((r["task"], r["variant"]) for r in layout_rows):
            vals = [
                rate[(task, "L0", s, v, p)]["success_rate"]
                for p in ("expert", "blind")
                for s in SPLITS
            ]
            lines.append(f"| {task} | {v} | " + " | ".join(f"{x:.2f}" for x in vals) + " |")
    layouts = {(r["task"], r["variant"]) for r in layout_rows}
    variant_rows = [
        r for r in rows if r["variant"] is not None and (r["task"], r["variant"]) not in layouts
    ]
    if variant_rows:
        variants = [v for v in VARIANTS if any(r["variant"] == v for r in variant_rows)]
        lines += ["", "Zero-shot variants, expert success at L0 (IID):", ""]
        lines += ["| task | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
        for task in dict.fromkeys(r["task"] for r in variant_rows):
            got = {r["variant"]: r["success_rate"] for r in variant_rows if r["task"] == task}
            lines.append(
                f"| {task} | "
                + " | ".join(f"{got[v]:.2f}" if v in got else "-" for v in variants)
                + " |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=50, help="episodes per cell")
    parser.add_argument("--tasks", nargs="*", default=sorted(TASKS), help="tasks (default: all)")
    parser.add_argument("--levels", nargs="*", default=list(LEVELS), choices=list(LEVELS))
    parser.add_argument(
        "--seed", type=int, default=42, help="the run seed whose episodes are played"
    )
    parser.add_argument("--no-variants", action="store_true", help="skip the zero-shot table")
    parser.add_argument("--workers", type=int, default=1, help="processes")
    parser.add_argument(
        "--out", default=None, help="markdown file whose benchmark section is rewritten"
    )
    parser.add_argument(
        "--rows-dir", default=None, help="keep (and reuse) each task and level's rows here"
    )
    args = parser.parse_args(argv)
    for task in args.tasks:
        try:
            task_class(task)
        except (ValueError, ImportError) as err:
            parser.error(f"--tasks: {err}")
    start = time.time()
    jobs = []
    for t in args.tasks:
        variants = (
            ()
            if args.no_variants or t not in TASKS  # zero-shot variants: the tabletop's
            else tuple(
                v
                for v in VARIANTS
                if v not in TASK_VARIANTS
                or v in TASKS[t].RECEPTACLE_VARIANTS + getattr(TASKS[t], "LAYOUT_VARIANTS", ())
            )
        )
        for i, lv in enumerate(args.levels):
            jobs.append(
                (t, lv, args.episodes, args.seed, variants if i == 0 else (), args.rows_dir)
            )
    jobs.sort(key=lambda j: args.levels.index(j[1]))  # every task's L0 first, then L1, ...
    if args.rows_dir:
        os.makedirs(args.rows_dir, exist_ok=True)
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            parts = list(tqdm(pool.map(_job, jobs), total=len(jobs), desc="tasks x levels"))
    else:
        parts = [_job(j) for j in tqdm(jobs, desc="tasks x levels")]
    rows = [r for part in parts for r in part]
    seconds = time.time() - start
    command = "python -m dipole_trl.evaluation.benchmark_table " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    text = _markdown(rows, args.episodes, command.strip(), seconds)
    if args.out:
        doc = open(args.out).read() if os.path.exists(args.out) else f"{BEGIN}\n{END}\n"
        if BEGIN not in doc:
            doc += f"\n{BEGIN}\n{END}\n"
        doc = re.sub(
            re.escape(BEGIN) + ".*?" + re.escape(END),
            lambda _: f"{BEGIN}\n{text}\n{END}",
            doc,
            flags=re.S,
        )
        with open(args.out, "w") as f:
            f.write(doc)
    sys.stdout.write(text + "\n")
    sys.stdout.write(json.dumps({"rows": rows, "seconds": round(seconds, 1)}) + "\n")
    return rows


if __name__ == "__main__":
    main()
