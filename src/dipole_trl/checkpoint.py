"""Training checkpoints: written atomically, checked on load, enough to resume exactly.

A checkpoint is one ``torch.save`` file holding plain containers and tensors only (it
loads with ``weights_only=True``)::

    format        "dipole_trl.checkpoint"        version   CHECKPOINT_VERSION
    policy        {"name", "action_dim", "proprio_dim", "overrides"}   rebuilds the net
    model         the policy's state_dict (normalization buffers included)
    ema           the EMA's state_dict (its copy of the policy and its update count)
    optimizer     AdamW state            lr_scheduler   LambdaLR state
    step          optimization steps done
    rng           torch / numpy / python generator states
    config        the run's configuration (a dict)
    extra         anything else the caller stores (normalizer statistics, commit, ...)

The file is written to a temporary name in the same directory, flushed to disk, then
renamed over the target, so a crash leaves either the old or the new checkpoint, never
a partial one. TorchRL's ``torchrl.checkpoint`` saves components, not this training
state with its exactness guarantees, hence this module.
"""

from __future__ import annotations

import os
import random
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dipole_trl.policy import DiffusionPolicy, make_policy

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "get_rng_state",
    "load_checkpoint",
    "load_policy",
    "policy_spec",
    "save_checkpoint",
    "set_rng_state",
]

CHECKPOINT_FORMAT = "dipole_trl.checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, corrupt, partial, or does not match the run."""


def policy_spec(name: str, *, action_dim: int, proprio_dim: int, **overrides: Any) -> dict:
    """What :func:`load_policy` needs to rebuild a policy: the arguments of ``make_policy``."""
    clean = {k: list(v) if isinstance(v, tuple) else v for k, v in overrides.items()}
    return {"name": name, "action_dim": action_dim, "proprio_dim": proprio_dim, "overrides": clean}


def build_policy(spec: Mapping[str, Any], *, seed: int | None = None) -> DiffusionPolicy:
    """``make_policy`` from a :func:`policy_spec` dict.

    Keyword Args:
        seed: initialize the weights from this torch seed, leaving the caller's RNG
            untouched (the recipe's "untrained network" baseline); ``None`` draws them
            from the current RNG.
    """
    # tuples (down_dims, nested keys) come back from plain containers as lists
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in spec["overrides"].items()}
    if seed is None:
        return make_policy(
            spec["name"],
            action_dim=spec["action_dim"],
            proprio_dim=spec["proprio_dim"],
            **overrides,
        )
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return build_policy(spec)


def get_rng_state() -> dict:
    """The torch (CPU, and CUDA when present), numpy and python generator states."""
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), *np_state[2:]],
        "python": _tuple_to_list(random.getstate()),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restores what :func:`get_rng_state` returned."""
    torch.set_rng_state(state["torch"])
    name, keys, *rest = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), *rest))
    random.setstate(_list_to_tuple(state["python"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _tuple_to_list(x):
    return [_tuple_to_list(v) for v in x] if isinstance(x, tuple) else x


def _list_to_tuple(x):
    return tuple(_list_to_tuple(v) for v in x) if isinstance(x, list) else x


def save_checkpoint(path: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Writes ``state`` (see the module docstring) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **state}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(
    path: str | os.PathLike,
    *,
    expect: Mapping[str, Any] | None = None,
    map_location: str | torch.device = "cpu",
) -> dict:
    """Reads and checks a checkpoint.

    Args:
        path: the file.

    Keyword Args:
        expect: entries that must match, e.g. ``{"policy": spec}``; the first mismatch
            is reported with both values.
        map_location: passed to ``torch.load``.

    Raises:
        CheckpointError: the file is missing, unreadable (corrupt or partial), of
            another format or version, or does not match ``expect``.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises several types for truncated / garbled files
        raise CheckpointError(
            f"checkpoint {path} is corrupt or partial ({type(err).__name__}: {err}); "
            "delete it or point --checkpoint at another file"
        ) from err
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path} is not a dipole_trl checkpoint (format {state.get('format') if isinstance(state, dict) else type(state).__name__!r})"
        )
    if state.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has version {state.get('version')}, this dipole_trl reads version {CHECKPOINT_VERSION}"
        )
    for key, value in (expect or {}).items():
        if _plain(state.get(key)) != _plain(value):
            raise CheckpointError(
                f"checkpoint {path} does not match this run: {key!r} is {state.get(key)!r} "
                f"in the checkpoint and {value!r} here"
            )
    return state


def _plain(x):
    if isinstance(x, Mapping):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def load_policy(
    path: str | os.PathLike, *, ema: bool = True, map_location: str = "cpu"
) -> DiffusionPolicy:
    """Rebuilds the policy of a checkpoint, with its EMA weights by default, in eval mode."""
    state = load_checkpoint(path, map_location=map_location)
    policy = build_policy(state["policy"])
    if ema and state.get("ema") is not None:
        weights = {
            k[len("module.") :]: v for k, v in state["ema"].items() if k.startswith("module.")
        }
    else:
        weights = state["model"]
    policy.load_state_dict(weights)
    return policy.eval()
