"""DIPOLE, offline: demonstrations -> training -> evaluation in simulation, as one job.

``python -m dipole_trl.train --preset quick --task close_box --level L0 --out runs/quick``
(:mod:`~dipole_trl.train.job` has the usage; ``--help`` lists every flag);
``recipes/offline_dipole.py`` is the same job read top to bottom: the same flags and the
same steps, hence the same weights, without resume, periodic checkpoints or DDP.

The package, bottom-up (each file imports only those above it in this list)::

    run_data.py    the run's episodes: the benchmark's, or a --dataset directory's
    validation.py  held-out figures without a simulator (OfflineValidation, ValidationLog)
    job.py         the command line (parse_config), --out (prepare_out), devices, ranks (Run)
    factories.py   the run's parts: demonstrations, sampler, policy, validation, optimizer
    eval_stage.py  the final evaluation in simulation and its results files (evaluate)
    loop.py        the training loop (train) and its step (update, DivergenceGuard)
    cli.py         main(): flags -> train(), SIGTERM handling
    __main__.py    python -m dipole_trl.train

Checkpoints are written and read by :mod:`dipole_trl.checkpoint`
(:func:`~dipole_trl.checkpoint.save_run_checkpoint`,
:func:`~dipole_trl.checkpoint.restore_training_state`).

From Python, :func:`train` runs a :class:`TrainConfig` and returns its summary::

    from dipole_trl.configs.run import preset_config
    from dipole_trl.train import train
    report = train(preset_config("smoke", out="runs/smoke"))
"""

from __future__ import annotations

from dipole_trl.checkpoint import save_run_checkpoint
from dipole_trl.configs.run import PRESETS, TrainConfig
from dipole_trl.train.cli import main
from dipole_trl.train.eval_stage import evaluate
from dipole_trl.train.factories import (
    demonstrations,
    make_demo_buffer,
    make_micro_loss,
    make_run_optimizer,
    make_run_policy,
    make_validation,
)
from dipole_trl.train.job import (
    RUN_OUTPUTS,
    Run,
    git_commit,
    parse_config,
    prepare_out,
    start_run,
)
from dipole_trl.train.loop import DivergenceGuard, train, update, write_train_summary

__all__ = [
    "PRESETS",
    "RUN_OUTPUTS",
    "DivergenceGuard",
    "Run",
    "TrainConfig",
    "demonstrations",
    "evaluate",
    "git_commit",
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
