"""The training job (DIPOLE, offline: demonstrations -> training -> evaluation): its frame.

Usage::

    # the README's main command: generate demos, train, evaluate (2-core CPU, ~30 min)
    python -m dipole_trl.train --preset quick --task close_box --level L0 --out runs/quick

    # the whole pipeline in about a minute (tests)
    python -m dipole_trl.train --preset smoke --out runs/smoke

    # the paper's Table S1 (GPU), a baseline or an ablation a flag away
    python -m dipole_trl.train --preset paper --task pick_butter --level L2 --device cuda
    python -m dipole_trl.train --preset paper --model rgb_resnet18
    python -m dipole_trl.train --preset paper --model dipole_no_dropout

    # continue an interrupted run exactly where its last checkpoint left it (with the
    # run's own flags: a changed training field is refused, naming it)
    python -m dipole_trl.train --preset quick --out runs/quick --resume

    # an --out holding another run is refused; --overwrite clears that run first
    python -m dipole_trl.train --preset smoke --out runs/smoke --overwrite

    # data-parallel training (gloo on CPU, NCCL on GPUs), rank 0 logs and saves
    torchrun --nproc_per_node=2 -m dipole_trl.train --preset smoke --out runs/ddp

    # evaluate any saved checkpoint on any task, level and split
    python recipes/evaluate_checkpoint.py runs/quick/checkpoint.pt --task close_box --split ood

Every field of :class:`~dipole_trl.configs.run.TrainConfig` and of the policy's
:class:`~dipole_trl.configs.policy.PolicyConfig` is a flag (``--model``, ``--down-dims
64 128 256``, ``--no-eval-masked``; ``--help`` lists them); ``--preset`` sets several at
once and the other flags override it. Outputs in ``--out``: ``results.json``,
``results.md``, ``success.png``, ``videos/``, ``checkpoint.pt`` (final, EMA included),
``checkpoints/step_*.pt``, ``logs/`` (CSV or wandb), ``config.json``.

This module holds what frames the job, not the training itself: :func:`parse_config`
(the flags, checked before any work), :func:`prepare_out` (``--out`` holds this run
only), :func:`start_run` (device, precision, ranks: a :class:`Run`) and the process
group of a data-parallel launch (:func:`join_process_group`, :func:`leave_process_group`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from datetime import timedelta
from pathlib import Path

import torch
import torch.distributed as dist
import tyro

from dipole_trl.atomic import remove_stale_temporaries, write_json_atomic
from dipole_trl.configs.policy import ConfigError, PolicyConfig
from dipole_trl.configs.run import PRESETS, TrainConfig, check_resume, preset_config
from dipole_trl.envs import LEVELS, task_class
from dipole_trl.optim import autocast_dtype
from dipole_trl.runtime import (
    available_memory_gb,
    resolve_device,
    resolve_memory_format,
    runtime_info,
)
from dipole_trl.train.run_data import POLICY_FIELDS, RUN_FIELDS, resolve_dataset, run_episodes

__all__ = [
    "RUN_OUTPUTS",
    "Run",
    "git_commit",
    "join_process_group",
    "leave_process_group",
    "parse_config",
    "prepare_out",
    "start_run",
]


def parse_config(
    argv: Sequence[str] | None = None, *, description: str | None = None
) -> TrainConfig:
    """``--preset`` and ``--model`` first (they set the defaults), then every flag over them.

    ``description`` heads ``--help`` (default: this module's usage). Exits
    (``SystemExit``) naming the flag on a bad value.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default=TrainConfig.preset)
    pre.add_argument("--model", default=PolicyConfig.model)
    known, _ = pre.parse_known_args(argv)
    if known.preset not in PRESETS:
        raise SystemExit(f"--preset: got {known.preset!r}, expected one of {sorted(PRESETS)}")
    try:  # the one check of the model's name: the registry's, in building its defaults
        default = preset_config(known.preset, known.model)
    except ConfigError as err:
        raise SystemExit(f"--model: {err}") from None
    try:
        # the policy is the run's one nested config: its flags carry no prefix
        cfg = tyro.cli(
            TrainConfig,
            default=default,
            args=argv,
            description=__doc__ if description is None else description,
            config=(tyro.conf.OmitArgPrefixes,),
        )
    except ConfigError as err:  # a contradictory flag, named by the config
        raise SystemExit(f"error: {err}") from None
    if not 0 <= cfg.seed < 2**31:
        raise SystemExit(f"--seed: got {cfg.seed}, expected 0 <= seed < 2**31")
    if not cfg.dart_noise >= 0.0:
        raise SystemExit(f"--dart-noise: got {cfg.dart_noise}, expected metres >= 0")
    if cfg.dart_steps < 0 or (cfg.dart_steps and not cfg.dart_noise > 0.0):
        raise SystemExit(
            f"--dart-steps: got {cfg.dart_steps} with --dart-noise {cfg.dart_noise}, "
            "expected steps >= 0, and a noise > 0 when steps > 0"
        )
    try:  # every run field, and the task and level, before any work
        cfg.check()
        sim_class = task_class(cfg.task)
    except (ConfigError, ValueError, ImportError) as err:
        raise SystemExit(f"error: {err}") from None
    if not cfg.skip_eval:
        _check_eval_memory(cfg, sim_class.ENV_MEMORY_GB)
    if cfg.level not in LEVELS:
        raise SystemExit(f"--level: got {cfg.level!r}, expected one of {list(LEVELS)}")
    try:  # --dataset: its sizes, simulator and episodes, before any work
        cfg = resolve_dataset(cfg, explicit=_explicit_fields(argv))
    except ConfigError as err:
        raise SystemExit(f"error: {err}") from None
    return cfg


def _check_eval_memory(cfg: TrainConfig, per_env_gb: float) -> None:
    """Refuses, before any work, an evaluation batch whose envs would not fit the memory
    available now (a LIBERO env holds ~0.75 GB: 20 of them were killed by the OOM killer)."""
    available = available_memory_gb()
    need = cfg.eval_envs * per_env_gb
    if available is not None and need > available:
        fits = max(1, int(available // per_env_gb))
        raise SystemExit(
            f"--eval-envs: {cfg.eval_envs} envs of {cfg.task!r} hold about {need:.1f} GB "
            f"({per_env_gb:.2f} GB each, measured), more than the {available:.1f} GB "
            f"available now; pass --eval-envs {fits} or fewer"
        )


def _explicit_fields(argv: Sequence[str]) -> set[str]:
    """The dataset-fixed fields whose flags ``argv`` holds (:mod:`dipole_trl.train.run_data`)."""
    flags = {**RUN_FIELDS, **POLICY_FIELDS, "num_demos": "--num-demos"}
    return {
        name
        for name, flag in flags.items()
        if any(arg == flag or arg.startswith(flag + "=") for arg in argv)
    }


#: What a run writes in its --out: what --overwrite clears.
RUN_OUTPUTS = (
    "config.json",
    "checkpoint.pt",
    "checkpoints",
    "logs",
    "videos",
    "eval",
    "results.json",
    "results.md",
    "success.png",
    "train_summary.json",
    "validation.json",
    "validation.png",
)


def prepare_out(out: Path, cfg: TrainConfig) -> None:
    """Makes ``out`` hold this run only, before any work; removes stale temporaries.

    Without ``resume``, a non-empty ``out`` is refused (another run's checkpoints would be
    overwritten and a later ``--resume`` would mix the two); ``overwrite`` clears the
    run outputs (:data:`RUN_OUTPUTS`) first, and refuses a directory holding anything
    else. With ``resume``, the run's ``config.json`` must match ``cfg``
    (:func:`~dipole_trl.configs.run.check_resume`).

    Raises:
        ConfigError: names ``out``, what it holds and the flags that would proceed.
    """
    for directory in (out, out / "checkpoints"):
        remove_stale_temporaries(directory)  # a killed save's leftovers
    entries = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if cfg.resume:
        recorded = out / "config.json"
        if recorded.is_file():
            try:
                stored = json.loads(recorded.read_text())
            except ValueError as err:
                raise ConfigError(f"--resume: {recorded} is not valid JSON ({err})") from None
            check_resume(stored, cfg, str(recorded))
    elif entries:
        if not cfg.overwrite:
            raise ConfigError(
                f"--out {out}: holds {entries[:6]}{' ...' if len(entries) > 6 else ''} "
                "(another run?); pass --resume to continue it, --overwrite to clear it, or "
                "another --out"
            )
        unknown = [name for name in entries if name not in RUN_OUTPUTS]
        if unknown:
            raise ConfigError(
                f"--overwrite: {out} also holds {unknown}, which no run writes; remove them "
                "or pick another --out (nothing was deleted)"
            )
        for name in entries:
            path = out / name
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    out.mkdir(parents=True, exist_ok=True)


def git_commit() -> str | None:
    """The checkout's commit, or None (an installed wheel, no git)."""
    cmd = ["git", "-C", str(Path(__file__).parent), "rev-parse", "HEAD"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except OSError:
        return None
    return proc.stdout.strip() if proc.returncode == 0 and proc.stdout.strip() else None




@dataclasses.dataclass
class Run:
    """Where and how a run executes (:func:`start_run`)."""

    device: torch.device
    #: the autocast dtype; ``None``: plain fp32
    amp_dtype: torch.dtype | None
    memory_format: torch.memory_format
    #: processes (``WORLD_SIZE``) and this one's rank (``RANK``)
    world: int
    rank: int
    out: Path
    #: the checkout's commit (``None`` in an installed wheel)
    commit: str | None
    #: ``config.json``'s content: the run's fields, its policy and its runtime
    record: dict

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that logs, saves and evaluates."""
        return self.rank == 0


def start_run(cfg: TrainConfig, *, distributed: bool = True) -> Run:
    """Checks ``cfg``, resolves its device and precision, and, on rank 0, makes ``cfg.out``
    hold this run (:func:`prepare_out`) with its ``config.json``.

    Keyword Args:
        distributed: whether the caller runs data-parallel when launched by ``torchrun``
            (``WORLD_SIZE`` > 1); ``False`` refuses such a launch before any work.

    Raises:
        ConfigError: a field out of range, a ``cfg.dataset`` that disagrees with the run
            (:func:`~dipole_trl.train.run_data.check_dataset`), an ``out`` holding another run,
            or a ``torchrun`` launch that is not ``distributed``.
        ValueError: a batch that the ranks x ``grad_accum`` do not divide.
    """
    cfg.check()  # a config built in Python gets the command line's checks
    plan = run_episodes(cfg)  # a --dataset that disagrees with the run: refused before any file
    world, rank = int(os.environ.get("WORLD_SIZE", "1")), int(os.environ.get("RANK", "0"))
    if world > 1 and not distributed:
        raise ConfigError(
            f"WORLD_SIZE is {world} (a torchrun launch), but this caller trains in one "
            "process; data-parallel training is python -m dipole_trl.train's "
            "(torchrun --nproc_per_node=N -m dipole_trl.train ...)"
        )
    device = resolve_device(cfg.device, local_rank=int(os.environ.get("LOCAL_RANK", "0")))
    if device.type == "cuda":
        torch.cuda.set_device(device)
        torch.backends.cudnn.benchmark = cfg.cudnn_benchmark
        if cfg.tf32:  # matmuls and cuDNN convolutions in TF32
            torch.set_float32_matmul_precision("high")
            torch.backends.cudnn.allow_tf32 = True
    if cfg.batch_size % (world * cfg.grad_accum):
        raise ValueError(
            f"--batch-size {cfg.batch_size} must be divisible by the {world} ranks x "
            f"--grad-accum {cfg.grad_accum}"
        )
    amp_dtype = autocast_dtype(cfg.precision, device)
    memory_format = resolve_memory_format(cfg.memory_format, device)
    runtime = runtime_info(device, amp_dtype, memory_format, world)
    record = {
        **dataclasses.asdict(cfg),
        "policy": cfg.policy.to_dict(),
        "runtime": runtime,
        "episode_plan": plan.to_dict(),  # trained, held out, dropped (too short)
    }
    run = Run(device, amp_dtype, memory_format, world, rank, Path(cfg.out), git_commit(), record)
    if run.is_main:
        print(json.dumps({"runtime": runtime}), flush=True)
        # before any work: --out holds this run, or nothing (never two runs mixed)
        prepare_out(run.out, cfg)
        write_json_atomic(run.out / "config.json", record)
    return run



def join_process_group(run: Run, cfg: TrainConfig) -> None:
    """Joins the ranks of a ``torchrun`` launch (NCCL between GPUs, gloo between CPU
    processes), waiting at most ``cfg.dist_timeout_min`` minutes; a single process joins
    nothing."""
    if run.world > 1:
        dist.init_process_group(
            "nccl" if run.device.type == "cuda" else "gloo",
            timeout=timedelta(minutes=cfg.dist_timeout_min),
        )


def leave_process_group(world: int) -> None:
    """Waits for every rank, then leaves the process group (a no-op in one process)."""
    if world > 1 and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
