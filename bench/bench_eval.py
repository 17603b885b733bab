"""Evaluation throughput: rows per minute of the suite, the lockstep loop against the collector.

Usage::

    python bench/bench_eval.py --checkpoint runs/quick/checkpoint.pt   # the quick preset's rows
    python bench/bench_eval.py                                         # an untrained policy
    python bench/bench_eval.py --quick                                 # < 1 min, reduced

A row is one :func:`~dipole_trl.evaluation.evaluate` cell as the suite runs it: at the
quick preset (64 px, 256 points, To 1, horizon 16, Ta 8, U-Net (64, 128, 256), DDPM-100)
20 envs play 20 trials of close_box L0 IID. Each mode plays the same row:

* ``collector-latched``, ``collector-early``: the loop evaluation had before, a TorchRL
  ``Collector`` with ``MultiStepActorWrapper`` (`evaluate(loop="collector")`), episodes
  played to the time limit (the previous default) or ended at success (sub-envs fall out
  of phase and the policy is queried on sub-batches);
* ``lockstep-latched``, ``lockstep-early``: :func:`evaluate` now, one whole-batch policy
  call per chunk boundary, finished sub-envs parked until it; ``lockstep-early`` is the
  default.

Prints a markdown table (seconds, rows per minute, policy calls, mean batch per call,
successes); figures go to ``docs/performance.md``. ``--quick`` shrinks the row (8 trials on
4 envs, so that each sub-env plays two episodes and resets where its first one ended;
DDIM-10) so that the four modes run in about a minute.
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import datetime, timezone

import torch

from dipole_trl import make_policy
from dipole_trl.checkpoint import load_policy
from dipole_trl.evaluation import evaluate
from dipole_trl.configs.run import preset_policy_fields

MODES = ("collector-latched", "collector-early", "lockstep-latched", "lockstep-early")


def run_mode(mode, policy, *, num_trials, num_envs, seed):
    sizes = []
    hook = policy.register_forward_pre_hook(lambda m, args: sizes.append(args[0].batch_size[0]))
    start = time.perf_counter()
    try:
        summary = evaluate(
            policy,
            task="close_box",
            num_trials=num_trials,
            num_envs=num_envs,
            seed=seed,
            env_kwargs={"end_on_success": mode.endswith("early")},
            progress=False,
            loop=mode.split("-")[0],  # "collector" or "lockstep"
        )
    finally:
        hook.remove()
    seconds = time.perf_counter() - start
    return dict(
        mode=mode,
        seconds=seconds,
        calls=len(sizes),
        mean_batch=sum(sizes) / max(len(sizes), 1),
        successes=summary["successes"],
        trials=summary["trials"],
        mean_episode_length=summary["mean_episode_length"],
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="default: an untrained policy")
    parser.add_argument("--quick", action="store_true", help="the reduced row (< 1 min)")
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    parser.add_argument("--trials", type=int, default=None, help="default 20 (--quick: 8)")
    parser.add_argument("--envs", type=int, default=None, help="default 20 (--quick: 4)")
    parser.add_argument("--seed", type=int, default=2**31 + 42, help="the evaluation stream")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.checkpoint:
        policy = load_policy(args.checkpoint)
        source = args.checkpoint
    else:
        torch.manual_seed(0)
        policy = make_policy("dipole", action_dim=9, proprio_dim=9, **preset_policy_fields("quick"))
        source = "untrained quick-preset policy"
    trials = args.trials or (8 if args.quick else 20)
    envs = args.envs or (4 if args.quick else 20)
    if args.quick:
        policy.set_sampler("ddim", 10)
    policy.eval()
    cfg = policy.config
    print(
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.processor() or platform.machine()}, "
        f"torch {torch.__version__}, {args.threads} thread(s); {source}: {cfg.image_size} px, "
        f"{cfg.num_points} points, To {cfg.n_obs_steps}, T {cfg.horizon}, Ta {cfg.n_action_steps}, "
        f"{cfg.sampler}-{cfg.num_inference_steps}; close_box L0 IID, {trials} trials, {envs} envs"
        + "\n"
    )
    print("| loop | episodes end | seconds | rows / min | policy calls | mean batch | successes |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for mode in args.modes:
        r = run_mode(mode, policy, num_trials=trials, num_envs=envs, seed=args.seed)
        loop, end = mode.split("-")
        print(
            f"| {loop} | {'at success' if end == 'early' else 'time limit'} | {r['seconds']:.1f} "
            f"| {60 / r['seconds']:.2f} | {r['calls']} | {r['mean_batch']:.1f} "
            f"| {r['successes']} / {r['trials']} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
