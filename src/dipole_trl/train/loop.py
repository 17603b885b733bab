"""The training loop and its update step: :func:`train` runs a config from start to results.

:func:`train` is the job's steps (:mod:`~dipole_trl.train.factories`) plus what a long
run needs: resume from the last periodic checkpoint, periodic checkpoints (pruned to
``--keep-checkpoints``), DDP, logging with timings, held-out validation, and a
:class:`DivergenceGuard` that stops a diverged run before it saves. :func:`update` is one
optimization step, the one ``recipes/offline_dipole.py`` calls too.

From Python, :func:`train` runs a :class:`~dipole_trl.configs.run.TrainConfig` and
returns its summary::

    from dipole_trl.configs.run import preset_config
    from dipole_trl.train import train
    report = train(preset_config("smoke", out="runs/smoke"))
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from dipole_trl.atomic import write_json_atomic
from dipole_trl.checkpoint import (
    latest_checkpoint,
    prune_checkpoints,
    restore_training_state,
    save_run_checkpoint,
)
from dipole_trl.configs.run import TrainConfig, check_resume
from dipole_trl.objectives import DiffusionLoss
from dipole_trl.optim import EMA, accumulate_backward, encoder_grad_norms, make_logger
from dipole_trl.runtime import gather_ranks
from dipole_trl.train.eval_stage import evaluate
from dipole_trl.train.factories import (
    demonstrations,
    make_demo_buffer,
    make_micro_loss,
    make_run_optimizer,
    make_run_policy,
    make_validation,
)
from dipole_trl.train.job import Run, join_process_group, leave_process_group, start_run

__all__ = ["DivergenceGuard", "train", "update", "write_train_summary"]


def _clock(device: torch.device, sync: bool) -> float:
    """``time.perf_counter()``, after the device's queued work when ``sync`` (CUDA runs
    asynchronously: an unsynchronized reading times the launch, not the work)."""
    if sync and device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter()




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
        summary["param_checksums"] = gather_ranks(checksum.item(), run.world)
        summary["ranks_in_sync"] = len(set(summary["param_checksums"])) == 1
    if run.is_main:
        write_json_atomic(run.out / "train_summary.json", summary)
    return summary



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
    join_process_group(run, cfg)  # NCCL between GPUs, gloo between CPU processes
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
            leave_process_group(world)
            return None
    bar.close()
    guard.check(step)
    save(out / "checkpoint.pt")
    summary = write_train_summary(run, step=step, loss=loss, policy=policy, grad_accum=cfg.grad_accum)
    leave_process_group(world)
    if not run.is_main or cfg.skip_eval:
        return summary

    # ------------------------------------------------------------------ evaluation
    return evaluate(
        cfg, run, policy_cfg=policy_cfg, policy=policy, ema=ema, buffer=buffer, stats=stats,
        summary=summary, validation=validation,
    )  # fmt: skip

