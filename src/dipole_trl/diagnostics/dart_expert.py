"""The scripted expert under DART noise: when its approach ends, and whether it still succeeds.

Usage::

    # the figures of docs/benchmark.md
    python -m dipole_trl.diagnostics.dart_expert
    python -m dipole_trl.diagnostics.dart_expert --tasks pick_soup --noise 0.01 --steps 16 --layouts 12

Render off, one thread. First, over ``--approach-layouts`` layouts of each task, the step at
which the expert finishes its first waypoint (above the object, on the pick tasks) and
its second (the grasp height); these choose ``--dart-steps``. Then, for each noise and
``steps`` (0: every step), the expert's successes over ``--layouts`` layouts with the
noise of :class:`~dipole_trl.data.dart.DartExpertPolicy` on its executed position and
the expert continuing from the executed command, as in the generator's DART data.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict

from dipole_trl.data.dart import DartExpertPolicy
from dipole_trl.envs.core import episode_seed_of
from dipole_trl.envs.make import task_class
from dipole_trl.envs.observation import EPISODE_KEY, EXPERT_ACTION_KEY
from dipole_trl.keys import ACTION_KEY, STEP_COUNT_KEY

__all__ = ["approach_steps", "main", "successes"]


def approach_steps(task: str, level: str, layouts: int, seed: int) -> np.ndarray:
    """``[layouts, 2]``: the steps after which the expert's waypoints 0 and 1 are done."""
    cls, out = task_class(task), []
    for attempt in range(layouts):
        sim = cls(level, render=False, expert=True)
        sim.reset(episode_seed=episode_seed_of(seed, attempt))
        done = [None, None]
        for t in range(cls.MAX_STEPS):
            solved = sim.step(sim.expert_action())
            for k in range(2):
                if done[k] is None and sim.expert_waypoints_done > k:
                    done[k] = t + 1
            if solved:
                break
        out.append(done)
    return np.asarray(out, dtype=float)


def successes(task: str, level: str, noise: float, steps: int, layouts: int, seed: int):
    """Successes of the DART-perturbed expert and its mean episode length."""
    cls, policy = task_class(task), DartExpertPolicy(noise, seed, steps)
    ok, lengths = 0, []
    for attempt in range(layouts):
        sim = cls(level, render=False, expert=True)
        sim.EXPERT_FOLLOWS_EXECUTION = True
        sim.reset(episode_seed=episode_seed_of(seed, attempt))
        for t in range(cls.MAX_STEPS):
            td = TensorDict(
                {
                    EXPERT_ACTION_KEY: torch.as_tensor(sim.expert_action(), dtype=torch.float32),
                    EPISODE_KEY: torch.tensor([attempt]),
                    STEP_COUNT_KEY: torch.tensor([t]),
                }
            )
            if sim.step(policy(td)[ACTION_KEY].numpy()):
                ok, lengths = ok + 1, [*lengths, t + 1]
                break
    return ok, (float(np.mean(lengths)) if lengths else float("nan"))


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.diagnostics.dart_expert", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--tasks", nargs="+", default=["pick_soup", "close_box"])
    parser.add_argument("--level", default="L1")
    parser.add_argument("--noise", nargs="+", type=float, default=[0.01, 0.02])
    parser.add_argument("--steps", nargs="+", type=int, default=[16])
    parser.add_argument("--layouts", type=int, default=12)
    parser.add_argument("--approach-layouts", type=int, default=20)
    parser.add_argument("--seed", type=int, default=42)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    for task in args.tasks:
        done = approach_steps(task, args.level, args.approach_layouts, args.seed)
        first, second = done[:, 0], done[:, 1]
        print(
            f"{task} {args.level}: waypoint 0 done after median {np.median(first):g} steps "
            f"({first.min():g}-{first.max():g}), waypoint 1 after {np.median(second):g} "
            f"({len(done)} layouts)"
        )
        for noise in args.noise:
            for steps in args.steps:
                ok, length = successes(task, args.level, noise, steps, args.layouts, args.seed)
                print(
                    f"  noise {noise * 1000:g} mm on {'every step' if steps == 0 else f'steps < {steps}'}: "
                    f"{ok} / {args.layouts} succeed, {length:.1f} steps on average"
                )


if __name__ == "__main__":
    main()
