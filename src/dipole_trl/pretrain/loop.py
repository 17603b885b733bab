"""The optimization loop both encoder pretrainings share (MultiMAE, PonderV2).

Each pretraining brings its model and a ``step_losses(batch) -> {"loss": ..., ...}``;
this loop samples, back-propagates, steps the optimizer and the schedule, records the
total loss and logs every ``log_every`` steps (and the last).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Mapping

import torch
from tensordict import TensorDictBase

__all__ = ["dataset_record", "parse_command", "pretraining_loop", "write_summary"]


def dataset_record(root, meta: Mapping) -> dict:
    """Where a pretraining's frames came from: the first entries of its checkpoint's record."""
    info = meta.get("info", {})
    return {
        "dataset": str(root),
        "task": info.get("task"),
        "level": info.get("level"),
        "benchmark_version": info.get("benchmark_version"),
    }


def pretraining_loop(
    sample: Callable[[], TensorDictBase],
    step_losses: Callable[[TensorDictBase], Mapping[str, torch.Tensor]],
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    *,
    steps: int,
    log_every: int,
    log: Callable[[int, Mapping[str, torch.Tensor]], None],
) -> list[float]:
    """Runs ``steps`` optimization steps; returns every step's total loss (``"loss"``).

    Args:
        sample: draws the next batch (a demonstration buffer's ``sample``).
        step_losses: a batch -> the losses of one step; ``"loss"`` is minimized.
        optimizer, scheduler: stepped once per step, in that order.

    Keyword Args:
        steps: the number of steps.
        log_every: ``log(step, losses)`` every that many steps and at the last (0: never).
        log: writes one log line.
    """
    losses: list[float] = []
    for step in range(steps):
        out = step_losses(sample())
        optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        optimizer.step()
        scheduler.step()
        losses.append(float(out["loss"].detach()))
        if log_every and (step % log_every == 0 or step == steps - 1):
            log(step, out)
    return losses


def parse_command(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """Adds ``--seed`` and ``--threads``, parses ``argv``, sets up logging and the threads."""
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: leave)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    return args


def write_summary(out, summary: Mapping, per_step: tuple[str, ...]) -> None:
    """One JSON line on stdout: the checkpoint path and the summary without its per-step lists."""
    kept = {k: v for k, v in summary.items() if k not in per_step}
    sys.stdout.write(json.dumps({"out": str(out), **kept}) + "\n")
