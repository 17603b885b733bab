"""DIPOLE, offline, top to bottom: demonstrations -> policy -> loss -> training -> evaluation.

Usage::

    # the README's main command: generate demos, train, evaluate (2-core CPU, ~30 min)
    python recipes/offline_dipole.py --task close_box --level L0 --out runs/quick

    # the whole pipeline in about a minute
    python recipes/offline_dipole.py --preset smoke --out runs/smoke

    # the paper's Table S1 (GPU); a baseline or an ablation is a flag away
    python recipes/offline_dipole.py --preset paper --task pick_butter --level L2 --device cuda
    python recipes/offline_dipole.py --preset paper --model rgb_resnet18

    # evaluate the saved checkpoint on another split
    python recipes/evaluate_checkpoint.py runs/quick/checkpoint.pt --split ood

    # your own demonstrations (imported by dipole_trl.data.import_lerobot / _robomimic /
    # _zarr): sizes and camera from the data, held-out episodes validated offline
    python recipes/offline_dipole.py --dataset datasets/mine --out runs/mine

The flags are the job's (``--help`` lists them: ``--preset`` sets several at once, the
others override it; every field of ``TrainConfig`` and of the policy's ``PolicyConfig``).
This file is :func:`dipole_trl.train.train` without its operations: the same steps, the
same random draws in the same order, hence the same weights and the same loss at every
step (``tests/test_recipe.py`` compares them). It writes ``config.json``, ``logs/``,
``checkpoint.pt``, ``train_summary.json`` and the evaluation's ``results.json``,
``results.md``, ``success.png`` and ``videos/`` in ``--out``. What it leaves to
``python -m dipole_trl.train``: ``--resume`` and the periodic checkpoints it resumes
from, data-parallel training (``torchrun``), timings in the logs, SIGTERM handling.
"""

from __future__ import annotations

import sys

import numpy as np
import torch
from tqdm import trange

from dipole_trl.configs.policy import ConfigError
from dipole_trl.objectives import DiffusionLoss
from dipole_trl.train import (
    DivergenceGuard,
    demonstrations,
    evaluate,
    make_demo_buffer,
    make_micro_loss,
    make_run_optimizer,
    make_run_policy,
    make_validation,
    parse_config,
    save_run_checkpoint,
    start_run,
    update,
    write_train_summary,
)
from dipole_trl.optim import EMA, make_logger


def main(argv: list[str] | None = None) -> dict:
    # ------------------------------------------------------------------ config
    cfg = parse_config(argv, description=__doc__)  # a preset, then every flag over it
    if cfg.resume:
        raise SystemExit("--resume: this recipe trains from step 0; python -m dipole_trl.train resumes")
    try:  # the device and precision; --out must hold no other run
        run = start_run(cfg, distributed=False)
    except ConfigError as err:
        raise SystemExit(f"error: {err}") from None

    # ------------------------------------------------------------------ seed
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    # ------------------------------------------------------------------ demonstrations
    # --dataset DIR (an import of your own data), or the benchmark task's demonstrations,
    # generated once by its scripted expert and reused by every later run
    data = demonstrations(cfg)
    # windows of (n_obs_steps observations, horizon actions), as the policy config says
    buffer, stats = make_demo_buffer(cfg, data, run)

    # ------------------------------------------------------------------ policy
    # action and proprio sizes come from the data; normalization from its statistics
    policy, policy_cfg = make_run_policy(cfg, stats, run)

    # ------------------------------------------------------------------ loss, optimizer, EMA
    loss_module = DiffusionLoss(policy)  # epsilon prediction at a random diffusion step
    micro_loss = make_micro_loss(loss_module, run)  # under autocast with --precision bf16
    optimizer, scheduler = make_run_optimizer(cfg, policy)  # AdamW, warmup then cosine
    ema = EMA(policy, power=cfg.ema_power, max_decay=cfg.ema_max_decay)  # the copy evaluated

    # ------------------------------------------------------------------ training loop
    torch.manual_seed(cfg.seed)  # the stream of noise, diffusion steps and dropout masks
    logger = make_logger(cfg.logger, run.out / "logs", name=run.out.name, online=cfg.wandb_online)
    guard = DivergenceGuard(cfg, run, data)  # a NaN loss stops the run before any save
    # held-out denoising loss and action error (the held-out episodes; none: no figures)
    validation = make_validation(cfg, data, policy_cfg, run, logger)
    policy.train()
    for step in trange(1, cfg.total_steps + 1, desc="train", dynamic_ncols=True):
        log_now = step == 1 or step % cfg.log_every == 0
        loss, grad_norms = update(
            policy,
            buffer.sample(),
            micro_loss=micro_loss,
            optimizer=optimizer,
            scheduler=scheduler,
            ema=ema,
            grad_accum=cfg.grad_accum,
            grad_norms=log_now,  # per encoder: the paper's modality-collapse diagnostic
        )
        guard.observe(loss, step)
        if log_now:  # reading the loss waits for the device: only at log steps
            guard.check(step)
            logger.log_scalar("loss", loss.item(), step)
            logger.log_scalar("lr", scheduler.get_last_lr()[0], step)
            for part, value in grad_norms.items():
                logger.log_scalar(f"grad_norm/{part}", value, step)
        if validation.due(step):  # the EMA weights, in eval mode, off the training stream
            guard.check(step)
            validation(step, ema.module)
    guard.check(cfg.total_steps)

    # ------------------------------------------------------------------ save
    save_run_checkpoint(
        run.out / "checkpoint.pt",
        run,
        policy_cfg=policy_cfg,
        policy=policy,
        ema=ema,
        optimizer=optimizer,
        scheduler=scheduler,
        step=cfg.total_steps,
        buffer=buffer,
        data=data,
    )
    summary = write_train_summary(
        run, step=cfg.total_steps, loss=loss, policy=policy, grad_accum=cfg.grad_accum
    )
    if cfg.skip_eval:
        return summary

    # ------------------------------------------------------------------ evaluation
    # the EMA weights, the masked-modality rows and the baselines, on the same episodes
    # (a dataset of no simulator: the held-out figures only)
    return evaluate(
        cfg,
        run,
        policy_cfg=policy_cfg,
        policy=policy,
        ema=ema,
        buffer=buffer,
        stats=stats,
        summary=summary,
        validation=validation,
    )


if __name__ == "__main__":
    main(sys.argv[1:])
