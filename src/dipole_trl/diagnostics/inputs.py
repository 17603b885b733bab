"""A trained checkpoint and the demonstrations it was trained on, as the diagnostics read them
(:mod:`~dipole_trl.diagnostics.chunks`, :mod:`~dipole_trl.diagnostics.cue_swap`): their
shared flags, loading and observation window."""

from __future__ import annotations

import argparse

import torch
from tensordict import TensorDict

from dipole_trl.checkpoint import load_policy
from dipole_trl.data import DemonstrationBuffer

__all__ = [
    "add_checkpoint_args",
    "load_checkpoint_and_data",
    "observation_keys",
    "observation_window",
]


def add_checkpoint_args(parser: argparse.ArgumentParser) -> None:
    """``checkpoint``, ``data``, ``--raw`` and ``--threads``."""
    parser.add_argument("checkpoint")
    parser.add_argument("data", help="the demonstration dataset the checkpoint was trained on")
    parser.add_argument("--raw", action="store_true", help="trained weights instead of the EMA")
    parser.add_argument("--threads", type=int, default=2)


def load_checkpoint_and_data(args: argparse.Namespace):
    """``(policy, buffer)`` of the parsed flags; prints which, as the scripts' first line."""
    torch.set_num_threads(args.threads)
    policy = load_policy(args.checkpoint, ema=not args.raw)
    buffer = DemonstrationBuffer(args.data, horizon=1)
    print(f"checkpoint {args.checkpoint} ({'raw' if args.raw else 'EMA'}), data {args.data}\n")
    return policy, buffer


def observation_keys(policy) -> list:
    """The ``("observation", ...)`` keys the policy reads."""
    return [k for k in policy.in_keys if isinstance(k, tuple) and k[0] == "observation"]


def observation_window(policy, episode: TensorDict, step: int) -> TensorDict:
    """The policy's input at ``step`` of a demonstration: ``[1, To, ...]`` per key; the
    history before step 0 repeats the first frame, as in training (``data/buffer.py``)."""
    steps = torch.arange(step - policy.n_obs_steps + 1, step + 1).clamp(min=0)
    return TensorDict(
        {k: episode[k][steps].unsqueeze(0) for k in observation_keys(policy)}, batch_size=[1]
    )
