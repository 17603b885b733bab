"""Training checkpoints: written atomically, checked on load, enough to resume exactly.

A checkpoint is one ``torch.save`` file holding plain containers and tensors only (it
loads with ``weights_only=True``)::

    format        "dipole_trl.checkpoint"        version   CHECKPOINT_VERSION
    policy        PolicyConfig.to_dict()         rebuilds the net (``build_policy``)
    model         the policy's state_dict (normalization buffers included)
    ema           the EMA's state_dict (its copy of the policy and its update count)
    optimizer     AdamW state            lr_scheduler   LambdaLR state
    step          optimization steps done
    rng           torch / numpy / python generator states
    sampler       the demonstration sampler's state (where the data stream resumes)
    config        the run's configuration (a dict)
    extra         anything else the caller stores (normalizer statistics, commit, ...)

The file is written to a temporary name in the same directory, flushed to disk, then
renamed over the target, so a crash leaves either the old or the new checkpoint, never
a partial one. Version 1 files (the policy stored as ``{"name", "action_dim",
"proprio_dim", "overrides"}``) are read and their policy entry converted. TorchRL's ``torchrl.checkpoint`` saves components, not this training
state with its exactness guarantees, hence this module.

:func:`save_run_checkpoint` is the training job's writer (every rank's sampler and RNG
state, the run record, the data's camera); :func:`restore_training_state` its reader.
"""

from __future__ import annotations

import os
import random
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from dipole_trl.atomic import write_atomic
from dipole_trl.configs.policy import ConfigError, PolicyConfig
from dipole_trl.data.layout import DatasetLayout
from dipole_trl.policy import DiffusionPolicy
from dipole_trl.runtime import gather_ranks

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "get_rng_state",
    "load_checkpoint",
    "latest_checkpoint",
    "load_policy",
    "prune_checkpoints",
    "restore_training_state",
    "rng_bytes",
    "save_atomic",
    "save_checkpoint",
    "save_run_checkpoint",
    "set_rng_state",
    "training_state",
]

CHECKPOINT_FORMAT = "dipole_trl.checkpoint"
CHECKPOINT_VERSION = 2
_READABLE_VERSIONS = (1, 2)


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, corrupt, partial, or does not match the run."""


def build_policy(
    config: PolicyConfig | Mapping[str, Any], *, seed: int | None = None
) -> DiffusionPolicy:
    """The policy of a config (or of its :meth:`~PolicyConfig.to_dict`, as stored).

    Keyword Args:
        seed: initialize the weights from this torch seed, leaving the caller's RNG
            untouched (the "untrained network" baseline); ``None`` draws them from the
            current RNG.
    """
    if not isinstance(config, PolicyConfig):
        config = PolicyConfig.from_dict(config)
    if seed is None:
        return DiffusionPolicy.from_config(config)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return DiffusionPolicy.from_config(config)


def _config_from_v1(spec: Mapping[str, Any]) -> dict:
    """A version-1 policy entry (``make_policy`` arguments) as a ``PolicyConfig`` dict."""
    renamed = {"keep_one_modality": "dropout_keep_one"}
    overrides = {renamed.get(k, k): v for k, v in spec["overrides"].items()}
    model = spec["name"]
    # v1 stored every option whatever the model; keep those this model has
    defaults = PolicyConfig.for_model(model)
    has, pinned = defaults.to_dict(), defaults.encoder.fixed
    keep = {k: v for k, v in overrides.items() if v is not None and k in has and k not in pinned}
    config = PolicyConfig.for_model(
        model,
        action_dim=spec["action_dim"],
        proprio_dim=spec["proprio_dim"],
        **{k: tuple(v) if isinstance(v, list) else v for k, v in keep.items()},
    )
    return config.to_dict()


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


def rng_bytes(state: torch.Tensor) -> torch.Tensor:
    """A generator state as torch's setters require it: a CPU ``ByteTensor``, wherever the
    checkpoint was loaded to (``torch.load(map_location="cuda")`` moves it to the GPU)."""
    return state.detach().to("cpu", torch.uint8)


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restores what :func:`get_rng_state` returned (its tensors on any device)."""
    torch.set_rng_state(rng_bytes(state["torch"]))
    name, keys, *rest = state["numpy"]
    np.random.set_state((name, keys.cpu().numpy().astype(np.uint32), *rest))
    random.setstate(_list_to_tuple(state["python"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([rng_bytes(s) for s in state["cuda"]])


def _tuple_to_list(x):
    return [_tuple_to_list(v) for v in x] if isinstance(x, tuple) else x


def _list_to_tuple(x):
    return tuple(_list_to_tuple(v) for v in x) if isinstance(x, list) else x


def save_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """``torch.save(obj)`` through :func:`dipole_trl.atomic.write_atomic`: a crash leaves the
    old file or the new one, never a partial one."""
    return write_atomic(path, lambda f: torch.save(obj, f))


def save_checkpoint(path: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Writes ``state`` (see the module docstring) to ``path`` atomically."""
    return save_atomic(path, {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **state})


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
    if state.get("version") not in _READABLE_VERSIONS:
        raise CheckpointError(
            f"checkpoint {path} has version {state.get('version')}, this dipole_trl reads "
            f"versions {list(_READABLE_VERSIONS)}"
        )
    if state["version"] == 1 and isinstance(state.get("policy"), Mapping):
        state["policy"] = _config_from_v1(state["policy"])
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
    """Rebuilds the policy of a checkpoint, with its EMA weights by default, in eval mode.

    ``map_location`` is also the device the policy is returned on.
    """
    state = load_checkpoint(path, map_location=map_location)
    policy = build_policy(state["policy"])
    if ema and state.get("ema") is not None:
        weights = {
            k[len("module.") :]: v for k, v in state["ema"].items() if k.startswith("module.")
        }
    else:
        weights = state["model"]
    policy.load_state_dict(weights)
    return policy.to(map_location).eval()


def latest_checkpoint(run_dir: str | os.PathLike) -> Path | None:
    """The newest periodic checkpoint ``run_dir/checkpoints/step_*.pt`` (``None``: none yet)."""
    periodic = sorted((Path(run_dir) / "checkpoints").glob("step_*.pt"))
    return periodic[-1] if periodic else None


def prune_checkpoints(run_dir: str | os.PathLike, keep: int) -> list[Path]:
    """Removes all but the newest ``keep`` periodic checkpoints ``run_dir/checkpoints/step_*.pt``.

    Call it after the newest one is written: each file goes in one ``unlink`` (atomic),
    oldest first, so an interrupted prune leaves more than ``keep`` whole checkpoints,
    never fewer, and :func:`latest_checkpoint` still finds the newest. The final
    ``checkpoint.pt`` is not periodic and never removed. ``keep <= 0`` keeps every one.
    Returns the paths removed.
    """
    periodic = sorted((Path(run_dir) / "checkpoints").glob("step_*.pt"))
    doomed = periodic[:-keep] if keep > 0 else []
    for path in doomed:
        path.unlink(missing_ok=True)
    return doomed


def training_state(
    *,
    config: PolicyConfig,
    policy: torch.nn.Module,
    ema: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    step: int,
    sampler_state: Any,
    rng: Any,
    run_config: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict:
    """Everything :func:`restore_training_state` needs to continue a run exactly.

    ``rng`` is :func:`get_rng_state` and ``sampler_state`` the demonstration sampler's
    ``state_dict()`` (where the data stream resumes); under DDP, lists of them, one per rank.
    """
    return {
        "policy": config.to_dict(),
        "model": policy.state_dict(),
        "ema": ema.state_dict(),
        "optimizer": optimizer.state_dict(),
        "lr_scheduler": scheduler.state_dict(),
        "step": int(step),
        "rng": rng,
        "sampler": sampler_state,
        "config": dict(run_config or {}),
        "extra": dict(extra or {}),
    }


def restore_training_state(
    path: str | os.PathLike,
    *,
    config: PolicyConfig,
    policy: torch.nn.Module,
    ema: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    sampler: Any,
    rank: int = 0,
    map_location: str | torch.device = "cpu",
    check_run: Callable[[dict], None] | None = None,
) -> int:
    """Loads a :func:`training_state` checkpoint into the run's objects; returns its step.

    The checkpoint must hold the same policy config (a mismatch is refused naming the
    field); the RNG states (this ``rank``'s) and the sampler continue where they were.
    The states are read on the CPU whatever ``map_location`` says (kept for callers; the
    generators' states must be CPU byte tensors), then copied into the policy, EMA and
    optimizer on the devices they already live on: resuming works from any device to any.
    ``check_run``, if given, is called with the checkpoint's run configuration
    (``state["config"]``) before anything is loaded and raises to refuse it.
    """
    del map_location  # the objects' own devices decide where the tensors go
    state = load_checkpoint(path, map_location="cpu")
    stored, here = state.get("policy", {}), config.to_dict()
    try:  # a checkpoint older than a field holds none: the field's default, as it was built
        stored = PolicyConfig.from_dict(stored).to_dict()
    except (ConfigError, TypeError, ValueError):
        stored = dict(stored)  # no config this version builds: its fields are named below
    if stored != here:
        diff = [k for k in here if stored.get(k) != here[k]] + [k for k in stored if k not in here]
        pairs = "; ".join(
            f"{k} is {stored.get(k)!r} in the checkpoint and {here.get(k)!r} here" for k in diff
        )
        raise CheckpointError(f"checkpoint {path} does not match this run's policy: {pairs}")
    if check_run is not None:
        check_run(dict(state.get("config") or {}))
    policy.load_state_dict(state["model"])
    ema.load_state_dict(state["ema"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["lr_scheduler"])
    rng = state["rng"]
    set_rng_state(rng[rank] if isinstance(rng, list) else rng)
    if state.get("sampler") is None:
        raise CheckpointError(f"checkpoint {path} holds no sampler state; it cannot be resumed")
    sampler_state = state["sampler"]
    sampler.load_state_dict(
        sampler_state[rank] if isinstance(sampler_state, list) else sampler_state
    )
    return int(state["step"])


class RunInfo(Protocol):
    """What :func:`save_run_checkpoint` reads of a run (a :class:`dipole_trl.train.Run`)."""

    #: processes of the run (``WORLD_SIZE``)
    world: int
    #: the checkout's commit (``None`` in an installed wheel)
    commit: str | None
    #: ``config.json``'s content: the run's fields, its policy and its runtime
    record: dict

    @property
    def is_main(self) -> bool: ...


def save_run_checkpoint(
    path: str | os.PathLike,
    run: RunInfo,
    *,
    policy_cfg: PolicyConfig,
    policy: torch.nn.Module,
    ema: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    step: int,
    buffer: Any,
    data: str | os.PathLike,
) -> None:
    """Writes (rank 0, atomically) everything that resumes the run exactly at ``step``:
    weights, EMA, optimizer, schedule, every rank's sampler (``buffer.state_dict()``) and
    RNG state, the run record, and the data's camera (``data``'s metadata: the runner
    deploys with it where the dataset is not, ``PolicyRunner.from_checkpoint``).

    Under DDP a collective: every rank calls it.
    """
    state = training_state(
        config=policy_cfg,
        policy=policy,
        ema=ema,
        optimizer=optimizer,
        scheduler=scheduler,
        step=step,
        sampler_state=gather_ranks(buffer.state_dict(), run.world),
        rng=gather_ranks(get_rng_state(), run.world),
        run_config=run.record,
        extra={
            "commit": run.commit,
            "dataset": str(Path(data).resolve()),
            "camera": DatasetLayout.read(data).camera,
        },
    )
    if run.is_main:
        save_checkpoint(path, state)
