"""MetaWorld's scripted policies and blind replay through our core, per task, level and split.

Usage::

    # every task, L0, 10 episodes
    python -m dipole_trl.diagnostics.metaworld_experts
    python -m dipole_trl.diagnostics.metaworld_experts --tasks box-close,drawer-open --levels L0,L1,L2 --episodes 20

Plays episodes ``0 .. n-1`` of the stream seeded with ``--seed`` (default 10,000, the
evaluation seed) without rendering (the expert reads the state), ``MAX_STEPS`` = 200 steps
at most. *Blind replay* replays, open loop and without any observation, the per-step mean
of the first ``n`` successful IID expert episodes of the demonstration stream (seed 0),
padded with their last action; where it succeeds, a task measures no perception. Prints a
markdown table (the one in ``docs/benchmark.md``, "MetaWorld"), then one JSON line per row.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence

import numpy as np

from dipole_trl.envs import make_base_env
from dipole_trl.envs.metaworld import metaworld_task_names

__all__ = ["main", "mean_demonstration", "play"]


def play(task: str, level: str, split: str, episodes: int, seed: int, actions=None):
    """Success and actions of each of ``episodes`` episodes of the seeded stream, by the
    expert (``actions=None``) or replaying ``actions`` [L, 4] open loop."""
    env = make_base_env(task, level, split, render=False, expert=actions is None, seed=seed)
    out = []
    for _ in range(episodes):
        env.reset_state()
        success = truncated = False
        taken = []
        while not (success or truncated):
            t = len(taken)
            a = env.expert_action() if actions is None else actions[min(t, len(actions) - 1)]
            taken.append(a)
            success, truncated = env.step_state(a)
        out.append((success, np.stack(taken)))
    env.close()
    return out


def mean_demonstration(demos: list[np.ndarray]) -> np.ndarray:
    """The per-step mean of action sequences padded with their last action, [max L, 4]."""
    length = max(len(d) for d in demos)
    return np.stack(
        [np.concatenate([d, np.repeat(d[-1:], length - len(d), 0)]) for d in demos]
    ).mean(0)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.diagnostics.metaworld_experts",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument("--tasks", default=None, help="comma-separated names (default: all 50)")
    parser.add_argument("--levels", default="L0")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=10_000)
    args = parser.parse_args(argv)
    names = metaworld_task_names()
    tasks = names if args.tasks is None else [f"metaworld/{t}" for t in args.tasks.split(",")]
    rows = []
    print(
        f"| task | level | expert IID | expert OOD | blind IID | blind OOD |  "
        f"({args.episodes} episodes each)"
    )
    print("|---|---|---:|---:|---:|---:|")
    for task in tasks:
        for level in args.levels.split(","):
            start = time.time()
            row = {"task": task, "level": level, "episodes": args.episodes}
            demos = [a for ok, a in play(task, level, "iid", args.episodes, 0) if ok]
            mean = mean_demonstration(demos)
            for split in ("iid", "ood"):
                expert = play(task, level, split, args.episodes, args.seed)
                blind = play(task, level, split, args.episodes, args.seed, actions=mean)
                row[f"expert_{split}"] = float(np.mean([ok for ok, _ in expert]))
                row[f"blind_{split}"] = float(np.mean([ok for ok, _ in blind]))
            row["seconds"] = round(time.time() - start, 1)
            rows.append(row)
            print(
                f"| {task} | {level} | {row['expert_iid']:.2f} | {row['expert_ood']:.2f} "
                f"| {row['blind_iid']:.2f} | {row['blind_ood']:.2f} |",
                flush=True,
            )
    for row in rows:
        print(json.dumps(row))


if __name__ == "__main__":
    main()
