"""The benchmark's reference table: scripted-expert and blind-replay success rates.

Usage::

    python -m dipole_trl.envs.benchmark --episodes 50 --out docs/benchmark.md

For every task, level and split the privileged expert runs ``--episodes`` seeded
episodes (episode seeds ``EVAL_SEED + i``, without rendering: the expert reads the
state). The **blind baseline** replays, open loop and without any observation, the mean
of ``--episodes`` expert demonstrations of the same task and level (IID training seeds
``i``, padded with their last action to the longest one) on the same evaluation
episodes: a task where blind replay succeeds does not measure perception. A second
table runs the expert on the zero-shot variants at L0. ``--out`` rewrites the part of
the file between the ``<!-- benchmark:begin -->`` / ``<!-- benchmark:end -->`` markers.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from tqdm import tqdm

from dipole_trl.envs.base import VARIANTS, TabletopEnv
from dipole_trl.envs.make import TASKS, make_base_env
from dipole_trl.envs.randomization import LEVELS, SPLITS

__all__ = ["EVAL_SEED", "run_expert", "expert_actions", "mean_demonstration", "replay", "main"]

logger = logging.getLogger(__name__)
EVAL_SEED = 10_000
BEGIN, END = "<!-- benchmark:begin -->", "<!-- benchmark:end -->"


def _episode(
    env: TabletopEnv, seed: int, actions: np.ndarray | None = None
) -> tuple[bool, np.ndarray]:
    """One episode by the expert (``actions=None``) or open loop; returns (success, actions)."""
    env.reset_state(seed)
    taken = []
    for t in range(env.MAX_STEPS):
        a = env.expert_action() if actions is None else actions[min(t, len(actions) - 1)]
        taken.append(a)
        success, truncated = env.step_state(a)
        if success or truncated:
            return success, np.stack(taken)
    return False, np.stack(taken)


def run_expert(task: str, level: str, split: str, seeds, variant: str | None = None) -> list[bool]:
    """Expert successes over the given episode seeds."""
    env = make_base_env(task, level, split, render=False, expert=True, variant=variant)
    return [_episode(env, int(s))[0] for s in seeds]


def expert_actions(task: str, level: str, seeds) -> list[np.ndarray]:
    """Actions ``[L_i, 9]`` of successful IID expert episodes (the demonstrations)."""
    env = make_base_env(task, level, "iid", render=False, expert=True)
    out = []
    for s in seeds:
        success, actions = _episode(env, int(s))
        if success:
            out.append(actions)
    return out


def mean_demonstration(demos: list[np.ndarray]) -> np.ndarray:
    """The per-step mean of demonstrations padded with their last action, ``[max L, 9]``."""
    if not demos:
        raise ValueError("mean_demonstration: got no demonstration, expected at least one")
    length = max(len(d) for d in demos)
    padded = np.stack([np.concatenate([d, np.repeat(d[-1:], length - len(d), 0)]) for d in demos])
    mean = padded.mean(0)
    mean[:, 3:7] /= np.linalg.norm(mean[:, 3:7], axis=-1, keepdims=True).clip(1e-6)
    return mean


def replay(task: str, level: str, split: str, actions: np.ndarray, seeds) -> list[bool]:
    """Open-loop replay of one action sequence on each seeded episode."""
    env = make_base_env(task, level, split, render=False)
    return [_episode(env, int(s), actions)[0] for s in seeds]


def _row(args: tuple[str, str, int]) -> dict:
    task, level, n = args
    eval_seeds = range(EVAL_SEED, EVAL_SEED + n)
    mean = mean_demonstration(expert_actions(task, level, range(n)))
    row = {"task": task, "level": level}
    for split in SPLITS:
        row[f"expert_{split}"] = float(np.mean(run_expert(task, level, split, eval_seeds)))
        row[f"blind_{split}"] = float(np.mean(replay(task, level, split, mean, eval_seeds)))
    return row


def _variant_row(args: tuple[str, str, int]) -> dict:
    task, variant, n = args
    ok = run_expert(task, "L0", "iid", range(EVAL_SEED, EVAL_SEED + n), variant=variant)
    return {"task": task, "variant": variant, "expert": float(np.mean(ok))}


def _markdown(
    rows: list[dict], variant_rows: list[dict], n: int, command: str, seconds: float
) -> str:
    lines = [
        f"Produced by `{command}` in {seconds / 60:.1f} min on this project's 2-core CPU machine;",
        f"{n} seeded episodes per cell (episode seeds {EVAL_SEED}..{EVAL_SEED + n - 1}). Expert: the",
        "scripted privileged expert. Blind: the mean of the IID expert demonstrations of that task",
        "and level, replayed open loop without observations.",
        "",
        "| task | level | expert IID | expert OOD | blind IID | blind OOD |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['level']} | {r['expert_iid']:.2f} | {r['expert_ood']:.2f} | "
            f"{r['blind_iid']:.2f} | {r['blind_ood']:.2f} |"
        )
    if variant_rows:
        variants = [v for v in VARIANTS if any(r["variant"] == v for r in variant_rows)]
        lines += ["", "Zero-shot variants, expert success at L0:", ""]
        lines += ["| task | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
        for task in dict.fromkeys(r["task"] for r in variant_rows):
            cells = {r["variant"]: r["expert"] for r in variant_rows if r["task"] == task}
            lines.append(
                f"| {task} | "
                + " | ".join(f"{cells[v]:.2f}" if v in cells else "-" for v in variants)
                + " |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=50, help="episodes per cell")
    parser.add_argument("--tasks", nargs="*", default=sorted(TASKS), help="tasks (default: all)")
    parser.add_argument("--levels", nargs="*", default=list(LEVELS))
    parser.add_argument("--no-variants", action="store_true", help="skip the zero-shot table")
    parser.add_argument("--workers", type=int, default=1, help="processes")
    parser.add_argument(
        "--out", default=None, help="markdown file whose benchmark section is rewritten"
    )
    args = parser.parse_args(argv)
    for task in args.tasks:
        if task not in TASKS:
            parser.error(f"unknown task {task!r}; valid tasks are {sorted(TASKS)}")
    start = time.time()
    jobs = [(t, lv, args.episodes) for t in args.tasks for lv in args.levels]
    variant_jobs = []
    if not args.no_variants:
        for t in args.tasks:
            for v in VARIANTS:
                if v in ("bowl", "cup", "drawer") and v not in TASKS[t].RECEPTACLE_VARIANTS:
                    continue
                variant_jobs.append((t, v, args.episodes))
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        rows = list(tqdm(pool.map(_row, jobs), total=len(jobs), desc="tasks x levels"))
        variant_rows = list(
            tqdm(pool.map(_variant_row, variant_jobs), total=len(variant_jobs), desc="variants")
        )
    seconds = time.time() - start
    command = "python -m dipole_trl.envs.benchmark " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    text = _markdown(rows, variant_rows, args.episodes, command.strip(), seconds)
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
    sys.stdout.write(
        json.dumps({"rows": rows, "variants": variant_rows, "seconds": round(seconds, 1)}) + "\n"
    )


if __name__ == "__main__":
    main()
