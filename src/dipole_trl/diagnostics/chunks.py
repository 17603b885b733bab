"""How far a trained policy's executed chunks land from its own demonstrations, per sampler.

Usage::

    python -m dipole_trl.diagnostics.chunks runs/quick/checkpoint.pt data/close_box-L0-64px-512pts-seed42-v1
    python -m dipole_trl.diagnostics.chunks CKPT DATA --samplers ddpm:100 ddim:10 --raw
    python -m dipole_trl.diagnostics.chunks CKPT DATA --samplers ddpm:100 --starts 0 1 2 4 8 16

For windows of the first ``--episodes`` demonstrations (every other one, windows starting
at steps ``--starts``, default 1, 9, 17, 25; a row per start step besides), the policy
sees the demonstration's own observations and predicts a chunk; the figure is the mean distance (metres) between the executed chunk's end-effector positions
and the demonstrated ones. It separates "the network has not learned" from "the sampler
loses what it learned" (the DDIM vs DDPM figures of docs/policy.md and docs/results.md).
The diffusion noise is seeded per window, so the figures repeat.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Sequence

import torch

from dipole_trl import keys
from dipole_trl.data import DemonstrationBuffer
from dipole_trl.diagnostics.inputs import (
    add_checkpoint_args,
    load_checkpoint_and_data,
    observation_window,
)

__all__ = ["chunk_errors", "main"]


def chunk_errors(
    policy, buffer: DemonstrationBuffer, episodes: int, starts=(1, 9, 17, 25)
) -> dict[int, list[float]]:
    """``{start step: [mean miss (m) of each window starting there]}``."""
    ta = policy.n_action_steps
    errors = {t: [] for t in starts}
    for e in range(0, min(episodes, len(buffer.episodes)), 2):
        ep = buffer.episode(e)
        for t in starts:
            if t + ta > len(ep):
                continue
            torch.manual_seed(0)
            chunk = policy(observation_window(policy, ep, t))[keys.ACTION_CHUNK_KEY][0, :, :3]
            true = ep[keys.ACTION_KEY][t : t + ta, :3]
            errors[t].append((chunk - true).norm(dim=-1).mean().item())
    return errors


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.diagnostics.chunks", description=__doc__.splitlines()[0]
    )
    add_checkpoint_args(parser)
    parser.add_argument(
        "--samplers", nargs="+", default=["ddpm:100", "ddpm:25", "ddim:10", "ddim:100"]
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument(
        "--starts", type=int, nargs="+", default=[1, 9, 17, 25], help="window start steps"
    )
    args = parser.parse_args(argv)
    policy, buffer = load_checkpoint_and_data(args)
    print("| sampler | steps | window start | windows | mean miss (cm) | median (cm) |")
    print("|---|---:|---|---:|---:|---:|")
    for item in args.samplers:
        sampler, steps = item.split(":")
        policy.set_sampler(sampler, int(steps))
        per_start = chunk_errors(policy, buffer, args.episodes, args.starts)
        rows = [(str(t), v) for t, v in per_start.items() if v]
        rows.append(("all", [e for v in per_start.values() for e in v]))
        for start, errors in rows:
            print(
                f"| {sampler} | {steps} | {start} | {len(errors)} "
                f"| {100 * statistics.mean(errors):.1f} | {100 * statistics.median(errors):.1f} |"
            )


if __name__ == "__main__":
    main()
