"""DIPOLE, offline: demonstrations -> training -> evaluation in simulation, as one job.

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

``recipes/offline_dipole.py`` is this job read top to bottom: the same flags and the same
steps (:func:`start_run`, :func:`demonstrations`, :func:`make_demo_buffer`,
:func:`make_run_policy`, :func:`make_run_optimizer`, :func:`update`, :func:`evaluate`, ...),
hence the same weights, without resume, periodic checkpoints or DDP. The default preset
is ``quick``. Every field of :class:`~dipole_trl.configs.run.TrainConfig` and of the
policy's :class:`~dipole_trl.configs.policy.PolicyConfig` is a flag (``--model``, ``--down-dims
64 128 256``, ``--no-eval-masked``; ``--help`` lists them); ``--preset`` sets several at
once and the other flags override it. Outputs in ``--out``: ``results.json``,
``results.md``, ``success.png``, ``videos/``, ``checkpoint.pt`` (final, EMA included),
``checkpoints/step_*.pt``, ``logs/`` (CSV or wandb), ``config.json``.

From Python, :func:`train` runs a :class:`TrainConfig` and returns its summary::

    from dipole_trl.configs.run import preset_config
    from dipole_trl.train import train
    report = train(preset_config("smoke", out="runs/smoke"))
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from datetime import timedelta
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import tyro
from tqdm import tqdm

from dipole_trl.atomic import remove_stale_temporaries, write_json_atomic, write_text_atomic
from dipole_trl.checkpoint import (
    build_policy,
    get_rng_state,
    latest_checkpoint,
    prune_checkpoints,
    restore_training_state,
    save_checkpoint,
    training_state,
)
from dipole_trl.configs.policy import ConfigError, PolicyConfig
from dipole_trl.data import DemonstrationBuffer
from dipole_trl.data.demos import ensure_demonstrations
from dipole_trl.data.layout import DatasetLayout
from dipole_trl.envs import LEVELS, task_class
from dipole_trl.evaluation import make_cases, plot_success, results_table, run_suite
from dipole_trl.keys import ACTION_KEY, PROPRIO_KEY
from dipole_trl.modules.baselines import pretrained_from
from dipole_trl.objectives import DiffusionLoss
from dipole_trl.pretrain import load_pretrained_encoder
from dipole_trl.results_schema import read_results, write_results
from dipole_trl.configs.run import PRESETS, TrainConfig, check_resume, preset_config
from dipole_trl.run_data import (
    RUN_FIELDS,
    POLICY_FIELDS,
    dataset_layout,
    resolve_dataset,
    run_episodes,
    simulator_of,
)
from dipole_trl.runtime import (
    resolve_device,
    resolve_memory_format,
    runtime_info,
    set_memory_format,
)
from dipole_trl.optim import (
    EMA,
    accumulate_backward,
    autocast_dtype,
    encoder_grad_norms,
    make_logger,
    make_lr_scheduler,
    make_optimizer,
)
from dipole_trl.validation import OfflineValidation, ValidationLog, plot_validation

__all__ = [
    "PRESETS",
    "DivergenceGuard",
    "Run",
    "TrainConfig",
    "demonstrations",
    "evaluate",
    "main",
    "make_demo_buffer",
    "make_micro_loss",
    "make_run_optimizer",
    "make_run_policy",
    "make_validation",
    "parse_config",
    "prepare_out",
    "save_run_checkpoint",
    "start_run",
    "train",
    "update",
    "write_train_summary",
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
    try:
        PolicyConfig.for_model(known.model)
    except ConfigError as err:
        raise SystemExit(f"--model: {err}") from None
    try:
        default = preset_config(known.preset, known.model)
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
        task_class(cfg.task)
    except (ConfigError, ValueError, ImportError) as err:
        raise SystemExit(f"error: {err}") from None
    if cfg.level not in LEVELS:
        raise SystemExit(f"--level: got {cfg.level!r}, expected one of {list(LEVELS)}")
    try:  # --dataset: its sizes, simulator and episodes, before any work
        cfg = resolve_dataset(cfg, explicit=_explicit_fields(argv))
    except ConfigError as err:
        raise SystemExit(f"error: {err}") from None
    return cfg


def _explicit_fields(argv: Sequence[str]) -> set[str]:
    """The dataset-fixed fields whose flags ``argv`` holds (:mod:`dipole_trl.run_data`)."""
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


def _clock(device: torch.device, sync: bool) -> float:
    """``time.perf_counter()``, after the device's queued work when ``sync`` (CUDA runs
    asynchronously: an unsynchronized reading times the launch, not the work)."""
    if sync and device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter()


# ---------------------------------------------------------------------- the job's steps
# train() below is these steps plus resume, periodic checkpoints, DDP and logging;
# recipes/offline_dipole.py runs the same steps top to bottom.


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
            (:func:`~dipole_trl.run_data.check_dataset`), an ``out`` holding another run,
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


def demonstrations(cfg: TrainConfig, *, progress: bool = True) -> Path:
    """The run's dataset: ``cfg.dataset`` (checked against the run,
    :func:`~dipole_trl.run_data.check_dataset`), or the benchmark's demonstrations in
    ``cfg.data_dir``, generated by the scripted expert where missing (``cfg.gen_workers``
    processes; the held-out ones after the trained ones) and reused by every later run."""
    plan = run_episodes(cfg)
    if cfg.dataset:
        return Path(cfg.dataset)
    layout = dict(
        image_size=cfg.policy.image_size,
        num_points=cfg.policy.num_points,
        seed=cfg.seed,
        dart_noise=cfg.dart_noise,
        dart_steps=cfg.dart_steps,
    )
    if cfg.variant is not None:  # the task's own layout otherwise (dataset names unchanged)
        layout["variant"] = cfg.variant
    return ensure_demonstrations(
        cfg.data_dir,
        cfg.task,
        cfg.level,
        len(plan.train) + len(plan.val),
        workers=cfg.gen_workers,
        progress=progress,
        **layout,
    )


def make_demo_buffer(cfg: TrainConfig, data: Path, run: Run) -> tuple[DemonstrationBuffer, dict]:
    """The rank's sampler of training windows, and the normalizer statistics of the
    episodes trained on (all ranks': every rank normalizes alike).

    Each rank samples its own shard of the episodes trained on
    (:func:`~dipole_trl.run_data.run_episodes`: the first ``cfg.num_demos``), batches of
    ``batch_size / world`` on ``run.device``; ``cfg.prefetch`` background threads
    (``-1``: one on a GPU) prepare pinned batches. The window and the keys read come from
    the policy config: they cannot disagree. The buffer's ``state_dict`` is that of the
    batches returned, so that resumption stays exact.
    """
    trained_on = run_episodes(cfg).train
    prefetch = cfg.prefetch if cfg.prefetch >= 0 else int(run.device.type == "cuda")
    buffer = DemonstrationBuffer.for_policy(
        data,
        cfg.policy,
        batch_size=cfg.batch_size // run.world,
        prefetch=prefetch or None,
        device=run.device,
        seed=cfg.seed + run.rank,
        episodes=trained_on[run.rank :: run.world],
    )
    return buffer, buffer.normalizer_stats(episodes=trained_on)


def make_run_policy(cfg: TrainConfig, stats: dict, run: Run):
    """``(policy, policy_config)``: ``cfg.policy`` with the data's action and proprio
    sizes, its normalization set from ``stats``, the ``cfg.pretrained`` encoder loaded,
    on ``run.device`` in ``run.memory_format``.

    The weights are drawn from the current torch RNG: the same seed on every rank gives
    the same initial weights.
    """
    policy_cfg = cfg.policy.replace(
        action_dim=int(stats[ACTION_KEY]["min"].numel()),
        proprio_dim=int(stats[PROPRIO_KEY]["min"].numel()),
    )
    policy = build_policy(policy_cfg)
    policy.set_normalization(stats)
    if cfg.pretrained:  # before the EMA copy and the optimizer see the weights
        load_pretrained_encoder(policy, cfg.pretrained)
    policy.to(run.device)
    set_memory_format(policy, run.memory_format)  # before the EMA copy: both alike
    return policy, policy_cfg


def make_validation(cfg: TrainConfig, data: Path, policy_cfg: PolicyConfig, run: Run, logger=None):
    """The run's :class:`~dipole_trl.validation.ValidationLog` (rank 0): the held-out
    episodes of :func:`~dipole_trl.run_data.run_episodes`, validated every
    ``cfg.val_every`` steps (0: at every periodic checkpoint) and at the end; without
    held-out episodes it validates nothing."""
    plan = run_episodes(cfg)
    validation = None
    if plan.val and run.is_main:
        validation = OfflineValidation(
            data,
            policy_cfg,
            plan.val,
            windows=cfg.val_windows,
            batch_size=max(cfg.batch_size // run.world, 1),
            seed=cfg.seed,
            device=run.device,
        )
    return ValidationLog(
        validation,
        run.out / "validation.json",
        every=cfg.val_every or cfg.checkpoint_every,
        total_steps=cfg.total_steps,
        logger=logger,
        plan=plan.to_dict(),
    )


def make_run_optimizer(cfg: TrainConfig, policy):
    """``(optimizer, scheduler)``: AdamW with ``cfg.rgb_lr`` on the RGB encoder where the
    model has one, and the warmup-then-cosine schedule over ``cfg.total_steps``."""
    rgb_lr = cfg.rgb_lr > 0 and policy.obs_encoder.uses_rgb
    optimizer = make_optimizer(
        policy,
        lr=cfg.lr,
        betas=tuple(cfg.betas),
        weight_decay=cfg.weight_decay,
        module_lr={"obs_encoder.rgb_encoder": cfg.rgb_lr} if rgb_lr else None,
    )
    scheduler = make_lr_scheduler(
        optimizer, num_training_steps=cfg.total_steps, num_warmup_steps=cfg.warmup_steps
    )
    return optimizer, scheduler


def make_micro_loss(loss_module: torch.nn.Module, run: Run):
    """``batch -> loss_diffusion`` of ``loss_module`` under ``run``'s autocast (if any)."""

    def micro_loss(batch):
        with torch.autocast(
            run.device.type,
            dtype=run.amp_dtype or torch.float32,
            enabled=run.amp_dtype is not None,
        ):
            return loss_module(batch)["loss_diffusion"]

    return micro_loss


def update(
    policy,
    batch,
    *,
    micro_loss,
    optimizer,
    scheduler,
    ema: EMA,
    grad_accum: int = 1,
    no_sync=None,
    grad_norms: bool = False,
) -> tuple[torch.Tensor, dict[str, float] | None]:
    """One training step on ``batch``: backward (over ``grad_accum`` micro-batches), the
    optimizer and schedule steps, the EMA update.

    Returns:
        the batch's loss (detached, on the device: reading it waits for the step), and,
        with ``grad_norms``, the encoders' gradient norms before the step (the paper's
        modality-collapse diagnostic, Eq. 1), else ``None``.
    """
    optimizer.zero_grad(set_to_none=True)
    loss = accumulate_backward(micro_loss, batch, grad_accum, no_sync=no_sync)
    norms = encoder_grad_norms(policy) if grad_norms else None
    optimizer.step()
    scheduler.step()
    ema.update(policy)
    return loss, norms


class DivergenceGuard:
    """Remembers the first step whose loss was not finite, without waiting for the device,
    and refuses to go on past it when asked (at log steps and before every checkpoint,
    so that a diverged run never saves its weights).

    Under DDP, :meth:`check` is a collective: every rank stops together.
    """

    def __init__(self, cfg: TrainConfig, run: Run, data: Path):
        self.cfg, self.run, self.data = cfg, run, data
        # the first step whose loss was not finite (-1: none), kept on the device
        self.bad_step = torch.full((), -1, dtype=torch.long, device=run.device)

    def observe(self, loss: torch.Tensor, step: int) -> None:
        """Records ``loss`` as the loss of step ``step`` (1-based)."""
        bad = self.bad_step
        self.bad_step = torch.where(
            torch.isfinite(loss.detach()) | (bad >= 0), bad, torch.full_like(bad, step)
        )

    def check(self, at: int) -> None:
        """Raises ``FloatingPointError`` if a loss so far was not finite."""
        flag = self.bad_step
        if self.run.world > 1:  # a rank left in a collective would hang
            flag = flag.clone()
            dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        first = int(flag)
        if first >= 0:
            cfg = self.cfg
            raise FloatingPointError(
                f"training diverged: the loss is not finite (NaN or inf) since step {first} "
                f"(checked at step {at}); no checkpoint of these weights is written. Lower "
                f"--lr (now {cfg.lr}), check --precision ({cfg.precision}), or the "
                f"demonstrations in {self.data}"
            )


def _gather(obj, world: int):
    """Every rank's ``obj`` (a list), or ``obj`` itself in a single process."""
    if world == 1:
        return obj
    gathered = [None] * world
    dist.all_gather_object(gathered, obj)
    return gathered


def save_run_checkpoint(
    path: Path, run: Run, *, policy_cfg, policy, ema, optimizer, scheduler, step, buffer, data
) -> None:
    """Writes (rank 0, atomically) everything that resumes the run exactly at ``step``:
    weights, EMA, optimizer, schedule, every rank's sampler and RNG state, the run record.

    Under DDP a collective: every rank calls it.
    """
    state = training_state(
        config=policy_cfg,
        policy=policy,
        ema=ema,
        optimizer=optimizer,
        scheduler=scheduler,
        step=step,
        sampler_state=_gather(buffer.state_dict(), run.world),
        rng=_gather(get_rng_state(), run.world),
        run_config=run.record,
        # the data's camera (crop box, conventions) travels with the weights: the runner
        # deploys with it even where the dataset is not (PolicyRunner.from_checkpoint)
        extra={
            "commit": run.commit,
            "dataset": str(Path(data).resolve()),
            "camera": DatasetLayout.read(data).camera,
        },
    )
    if run.is_main:
        save_checkpoint(path, state)


def write_train_summary(run: Run, *, step: int, loss, policy, grad_accum: int) -> dict:
    """The training summary (``train_summary.json``, written by rank 0): steps, final loss,
    ranks, precision, device; under DDP each rank's parameter checksum, which must agree.

    Under DDP a collective: every rank calls it.
    """
    summary = {
        "steps": step,
        "final_loss": None if loss is None else loss.item(),
        "ranks": run.world,
        "precision": "bf16" if run.amp_dtype is not None else "fp32",
        "device": str(run.device),
        "grad_accum": grad_accum,
    }
    if run.world > 1:  # the ranks must hold identical weights after every synchronized step
        checksum = torch.stack([p.detach().double().sum() for p in policy.parameters()]).sum()
        summary["param_checksums"] = _gather(checksum.item(), run.world)
        summary["ranks_in_sync"] = len(set(summary["param_checksums"])) == 1
    if run.is_main:
        write_json_atomic(run.out / "train_summary.json", summary)
    return summary


def evaluate(
    cfg: TrainConfig,
    run: Run,
    *,
    policy_cfg: PolicyConfig,
    policy,
    ema: EMA,
    buffer: DemonstrationBuffer,
    stats: dict,
    summary: dict,
    validation: ValidationLog | None = None,
) -> dict:
    """The run's evaluation in simulation; writes ``results.json``, ``results.md``,
    ``success.png`` and ``videos/`` in ``run.out`` and returns the report.

    ``results.json`` also holds the held-out figures of ``validation`` (``"validation"``,
    plotted in ``validation.png``). A ``cfg.dataset`` that names no simulator of this
    library is not evaluated in one (the job says so once): its ``results.json`` holds
    the validation and no rows.

    The library's suite: the EMA weights on the training device, the masked rows
    (``cfg.eval_masked``, models reading both RGB and points), and the baselines (an
    untrained network of the same config and normalization, blind replay of ``buffer``'s
    demonstrations) on the same episodes (the seed rule of
    :mod:`dipole_trl.evaluation.suite`); with ``cfg.eval_raw`` the raw weights too.
    """
    held_out = validation.summary() if validation is not None else None
    if held_out is not None and held_out["history"]:
        plot_validation(held_out["history"], run.out / "validation.png")
    if simulator_of(cfg) is None:
        layout = dataset_layout(cfg)
        print(
            f"{cfg.dataset}: no simulation evaluation: the dataset ({layout.source}) names no "
            "simulator of this library (metadata.json info.task); its results are the "
            "held-out figures" + ("" if held_out else " (none: no episode held out)"),
            flush=True,
        )
        report = write_results(
            run.out / "results.json",
            [],
            benchmark_version=None,
            model=policy_cfg.model,
            task=None,
            level=None,
            seed=cfg.seed,
            preset=cfg.preset,
            dataset=cfg.dataset,
            pretrained=pretrained_from(policy),
            commit=run.commit,
            config=run.record,
            train=summary,
            validation=held_out,
        )
        write_text_atomic(
            run.out / "results.md",
            f"# {policy_cfg.model} on {cfg.dataset}\n\n{_validation_table(held_out)}\n",
        )
        return read_results(report)
    masked = ["none"]
    if cfg.eval_masked and policy_cfg.uses_rgb and policy_cfg.uses_points:
        masked += ["rgb", "point_cloud"]
    splits = cfg.eval_splits
    variants = (cfg.variant,)
    cases = make_cases(
        cfg.task, cfg.level, splits=splits, masked=masked, variants=variants, trials=cfg.eval_trials
    )
    baselines = (["untrained"] if cfg.eval_untrained else []) + (
        ["blind"] if cfg.eval_blind else []
    )
    untrained = (
        build_policy(policy_cfg, seed=cfg.seed).to(run.device) if cfg.eval_untrained else None
    )
    if untrained is not None:
        untrained.set_normalization(stats)  # same action range: only the learning is missing
        set_memory_format(untrained, run.memory_format)
    # the sampler compiled once per policy (CUDA graphs on a GPU): a chunk is 100 U-Net calls
    compile_mode = cfg.compile_sampler
    if compile_mode == "auto":
        compile_mode = "reduce-overhead" if run.device.type == "cuda" else "off"
    if compile_mode != "off":
        for evaluated in (ema.module, untrained, policy if cfg.eval_raw else None):
            if evaluated is not None:
                evaluated.compile_sampler(mode=compile_mode)
    suite = dict(seed=cfg.seed, num_envs=cfg.eval_envs, parallel=cfg.eval_parallel)
    rows = run_suite(
        ema.module.eval(),
        cases,
        baselines=baselines,
        untrained=untrained,
        demonstrations=buffer,
        video_dir=run.out / "videos",
        num_videos=cfg.num_videos,
        baseline_trials=cfg.eval_baseline_trials or None,
        **suite,
    )
    if cfg.eval_raw:
        raw = run_suite(
            policy.eval(),
            make_cases(
                cfg.task, cfg.level, splits=splits, variants=variants, trials=cfg.eval_trials
            ),
            progress=False,
            **suite,
        )
        rows += [{**r, "policy": "trained_raw"} for r in raw]
    report = write_results(
        run.out / "results.json",
        rows,
        model=policy_cfg.model,
        task=cfg.task,
        level=cfg.level,
        seed=cfg.seed,
        preset=cfg.preset,
        pretrained=pretrained_from(policy),
        commit=run.commit,
        config=run.record,
        train=summary,
        **({"dataset": cfg.dataset} if cfg.dataset else {}),
        validation=held_out,
    )
    table = results_table(rows)
    title = f"# {policy_cfg.model} on {cfg.task} {cfg.level}"
    write_text_atomic(run.out / "results.md", f"{title}\n\n{table}\n")
    plot_success(rows, run.out / "success.png")
    print(table)
    return read_results(report)


def _validation_table(held_out: dict | None) -> str:
    """The held-out figures at every validated step, as a Markdown table."""
    if not held_out or not held_out["history"]:
        return "No episode was held out: no validation figures."
    names = [k for k in held_out["history"][0] if k != "step"]
    lines = [
        f"Held out: episodes {held_out['episodes']} ({held_out['plan'].get('val_rule', '')}), "
        f"{held_out['windows']} windows.",
        "",
        "| step | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for h in held_out["history"]:
        lines.append(f"| {h['step']} | " + " | ".join(f"{h[n]:.4g}" for n in names) + " |")
    return "\n".join(lines)


# ---------------------------------------------------------------------- the job
def train(cfg: TrainConfig) -> dict | None:
    """Runs ``cfg``: demonstrations, training, evaluation; returns the results report.

    The report is ``results.json``'s content; with ``skip_eval`` (and on ranks other
    than 0) the training summary; ``None`` when stopped early by the test hook
    ``DIPOLE_TRL_STOP_AT_STEP``.
    """
    # ------------------------------------------------------------------ device, --out
    run = start_run(cfg)
    world, rank, device, out = run.world, run.rank, run.device, run.out
    # A test hook, not a user option: stop after this step as if the job were killed.
    stop_at_step = int(os.environ.get("DIPOLE_TRL_STOP_AT_STEP", "0"))

    # ------------------------------------------------------------------ seed
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    # ------------------------------------------------------------------ demonstrations
    # Rank 0 generates missing ones before it joins the process group, so that no rank
    # waits in a collective (NCCL's default timeout is 10 min, 100 paper-size
    # demonstrations can take longer): the others wait in the group's start, bounded by
    # --dist-timeout-min.
    if run.is_main:
        demonstrations(cfg)
    if world > 1:  # NCCL between GPUs, gloo between CPU processes
        dist.init_process_group(
            "nccl" if device.type == "cuda" else "gloo",
            timeout=timedelta(minutes=cfg.dist_timeout_min),
        )
    data = demonstrations(cfg, progress=False)
    buffer, stats = make_demo_buffer(cfg, data, run)

    # ------------------------------------------------------------------ policy, loss, optimizer, EMA
    policy, policy_cfg = make_run_policy(cfg, stats, run)
    loss_module = DiffusionLoss(policy)
    optimizer, scheduler = make_run_optimizer(cfg, policy)
    ema = EMA(policy, power=cfg.ema_power, max_decay=cfg.ema_max_decay)
    # DDP wraps the loss: its forward is the one call that touches every parameter.
    train_loss = loss_module
    if world > 1:
        ids = [device] if device.type == "cuda" else None
        train_loss = torch.nn.parallel.DistributedDataParallel(loss_module, device_ids=ids)
    # the loss of a micro-batch; DDP all-reduces once per step (no_sync on the others)
    micro_loss = make_micro_loss(train_loss, run)
    no_sync = train_loss.no_sync if world > 1 else None

    # ------------------------------------------------------------------ resume
    step, latest = 0, latest_checkpoint(out)
    if cfg.resume and latest is not None:
        step = restore_training_state(
            latest,
            check_run=lambda stored: check_resume(stored, cfg, f"checkpoint {latest}"),
            config=policy_cfg,
            policy=policy,
            ema=ema,
            optimizer=optimizer,
            scheduler=scheduler,
            sampler=buffer,
            rank=rank,
        )
        if run.is_main:
            print(json.dumps({"resumed_from": str(latest), "step": step}))
    elif cfg.resume and run.is_main:
        print(json.dumps({"resume": "no checkpoint found, starting fresh", "out": str(out)}))
    if step == 0:  # per-rank stream for noise, diffusion steps and dropout masks
        torch.manual_seed(cfg.seed + rank)

    # ------------------------------------------------------------------ logger
    logger = None
    if run.is_main:
        logger = make_logger(cfg.logger, out / "logs", name=out.name, online=cfg.wandb_online)
        logger.log_hparams({k: str(v) for k, v in run.record.items()})
    # held-out figures at every --val-every steps (rank 0; none without held-out episodes)
    validation = make_validation(cfg, data, policy_cfg, run, logger)
    validation.resume(step)

    def save(path: Path) -> None:
        save_run_checkpoint(
            path, run, policy_cfg=policy_cfg, policy=policy, ema=ema, optimizer=optimizer,
            scheduler=scheduler, step=step, buffer=buffer, data=data,
        )  # fmt: skip

    # ------------------------------------------------------------------ training loop
    policy.train()
    bar = tqdm(
        total=cfg.total_steps, initial=step, desc="train", disable=not run.is_main, dynamic_ncols=True
    )
    loss = None  # stays None when resumed from the final step (a run killed during evaluation)
    guard = DivergenceGuard(cfg, run, data)
    while step < cfg.total_steps:
        log_now = logger is not None and ((step + 1) % cfg.log_every == 0 or step == 0)
        # logged steps wait for the device, so their timings are the work's, not the queue's
        t0 = _clock(device, log_now)
        batch = buffer.sample()  # on the device
        t1 = _clock(device, log_now)
        loss, grad_norms = update(
            policy, batch, micro_loss=micro_loss, optimizer=optimizer, scheduler=scheduler,
            ema=ema, grad_accum=cfg.grad_accum, no_sync=no_sync, grad_norms=log_now,
        )  # fmt: skip
        step += 1
        guard.observe(loss, step)
        t2 = _clock(device, log_now)
        if log_now:
            if world == 1:  # under DDP only where every rank is (checkpoints, the end)
                guard.check(step)
            logger.log_scalar("loss", loss.item(), step)
            logger.log_scalar("lr", scheduler.get_last_lr()[0], step)
            logger.log_scalar("time_data_s", t1 - t0, step)
            logger.log_scalar("time_step_s", t2 - t1, step)
            for part, value in grad_norms.items():
                logger.log_scalar(f"grad_norm/{part}", value, step)
            bar.set_postfix(loss=f"{loss.item():.4f}")
        bar.update(1)
        if validation.due(step):
            if world == 1:  # no figures of diverged weights (a collective under DDP)
                guard.check(step)
            validation(step, ema.module)
        if step % cfg.checkpoint_every == 0 or step == cfg.total_steps:
            guard.check(step)
            save(out / "checkpoints" / f"step_{step:08d}.pt")
            if run.is_main:  # after the new one is whole: never fewer than K on disk
                prune_checkpoints(out, cfg.keep_checkpoints)
        if stop_at_step and stop_at_step <= step < cfg.total_steps:
            bar.close()
            if run.is_main:
                print(json.dumps({"stopped_at_step": step}))
            _shutdown(world)
            return None
    bar.close()
    guard.check(step)
    save(out / "checkpoint.pt")
    summary = write_train_summary(run, step=step, loss=loss, policy=policy, grad_accum=cfg.grad_accum)
    _shutdown(world)
    if not run.is_main or cfg.skip_eval:
        return summary

    # ------------------------------------------------------------------ evaluation
    return evaluate(
        cfg, run, policy_cfg=policy_cfg, policy=policy, ema=ema, buffer=buffer, stats=stats,
        summary=summary, validation=validation,
    )  # fmt: skip


def _terminated(prog: str):
    def handler(signum: int, frame) -> None:
        print(
            f"{prog}: stopped by signal {signal.Signals(signum).name}; "
            "--resume continues from the last checkpoint",
            file=sys.stderr,
            flush=True,
        )
        sys.exit(128 + signum)

    return handler


def _shutdown(world: int) -> None:
    if world > 1 and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def main(argv: Sequence[str] | None = None, prog: str = "dipole_trl.train") -> dict | None:
    """The command line: parses ``argv`` and runs :func:`train`.

    SIGTERM (a scheduler's preemption) unwinds like Ctrl-C, so that collectors and worker
    processes shut down; the last periodic checkpoint is where ``--resume`` starts. It
    says so on stderr, naming ``prog``: a run ended this way is otherwise silent.
    """
    signal.signal(signal.SIGTERM, _terminated(prog))
    cfg = parse_config(argv)
    try:
        return train(cfg)
    except ConfigError as err:  # a reused --out, a resume with other flags: named, no traceback
        raise SystemExit(f"error: {err}") from None


if __name__ == "__main__":
    main()
