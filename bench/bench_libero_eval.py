"""LIBERO evaluation on a CPU: one row played by sub-envs in this process or in worker processes.

Usage::

    python bench/bench_libero_eval.py                 # 8 trials of libero/alphabet_soup L0 IID
    python bench/bench_libero_eval.py --trials 4      # quicker

An untrained quick-preset DIPOLE (64 px, 256 points; DDIM-10, so that the envs' physics,
not the network, is what is timed) plays the row, which it fails: every episode runs to
LIBERO-Object's 280-step limit. Each mode plays the same episodes (the official init
states 0 .. trials - 1):

* ``serial``: ``SerialEnv`` of ``--envs`` sub-envs, all in this process;
* ``parallel``: ``ParallelEnv``, one worker process per sub-env (``evaluate(parallel=True)``,
  ``--eval-parallel`` of the training job).

Prints the env step's cost alone (one sub-env, no policy), a markdown table of the two modes
(seconds, seconds per episode) and the speed-up, parallel against serial in the same run;
figures go to ``docs/performance.md`` and ``docs/experiments.md``.
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import datetime, timezone

import numpy as np
import torch

from dipole_trl import make_policy
from dipole_trl.envs import make_base_env
from dipole_trl.envs.core import EVAL_STREAM_OFFSET
from dipole_trl.evaluation import evaluate
from dipole_trl.configs.run import preset_policy_fields


def step_cost(task: str, steps: int = 100) -> tuple[float, float]:
    """Seconds per control step of one sub-env: physics only, and with the 64 px render."""
    out = []
    for render in (False, True):
        env = make_base_env(task, seed=EVAL_STREAM_OFFSET, image_size=64, render=render)
        env.reset_state()
        zero = np.zeros(7)
        zero[6] = -1.0
        start = time.perf_counter()
        for _ in range(steps):
            env.step_state(zero)
            if render:
                env.sim.observe()
        out.append((time.perf_counter() - start) / steps)
        env.close()
    return out[0], out[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="libero/alphabet_soup")
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--envs", type=int, default=2, help="sub-envs (one per core)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    physics, rendered = step_cost(args.task)
    torch.manual_seed(0)
    policy = make_policy("dipole", action_dim=7, proprio_dim=9, **preset_policy_fields("quick"))
    policy.set_sampler("ddim", 10)
    policy.eval()
    print(
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} torch thread; {args.task} L0 IID, {args.trials} trials, "
        f"{args.envs} envs, untrained dipole (quick preset, DDIM-10)\n"
    )
    print(f"one env step: {physics * 1e3:.1f} ms physics, {rendered * 1e3:.1f} ms with the 64 px RGB-D render\n")
    print("| mode | seconds | s / episode | successes |")
    print("|---|---:|---:|---:|")
    seconds = {}
    for mode in ("serial", "parallel"):
        start = time.perf_counter()
        summary = evaluate(
            policy,
            task=args.task,
            num_trials=args.trials,
            num_envs=args.envs,
            seed=EVAL_STREAM_OFFSET + 42,
            parallel=mode == "parallel",
            progress=False,
        )
        seconds[mode] = time.perf_counter() - start
        print(
            f"| {mode} | {seconds[mode]:.1f} | {seconds[mode] / args.trials:.1f} "
            f"| {summary['successes']} / {summary['trials']} |",
            flush=True,
        )
    print(f"\nspeed-up, parallel / serial: {seconds['serial'] / seconds['parallel']:.2f}x")


if __name__ == "__main__":
    main()
