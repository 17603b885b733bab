"""The training run's data: the benchmark's demonstrations, or a dataset directory of one's own.

::

    --dataset DIR   DatasetLayout.read(DIR)  image size, points, camera, simulator
                    -> resolve_dataset(cfg)   the run's fields from the data; a flag that
                                              contradicts them is refused by name
                    -> plan_episodes          trained / held out for validation / dropped
    (no --dataset)  the benchmark's demonstrations of --task / --level in --data-dir:
                    the first --num-demos trained, the next --val-episodes held out

:func:`resolve_dataset` is what the command line applies (``explicit`` are the flags the
user typed); a :class:`~dipole_trl.configs.run.TrainConfig` built in Python goes through it
too, or through :func:`check_dataset`, which refuses fields that disagree with the data.

Examples:
    >>> from dipole_trl.configs.run import preset_config
    >>> run_episodes(preset_config("smoke", val_episodes=2)).to_dict()
    {'train': [0, 1, 2], 'val': [3, 4], 'dropped': {}, 'val_rule': 'the 2 episodes after --num-demos 3'}
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection
from pathlib import Path
from typing import Any

from dipole_trl.configs.policy import ConfigError
from dipole_trl.data.layout import DatasetLayout, EpisodePlan, plan_episodes
from dipole_trl.configs.run import TrainConfig

__all__ = [
    "check_dataset",
    "dataset_layout",
    "resolve_dataset",
    "run_episodes",
    "simulator_of",
]

#: The run fields a dataset fixes, with their flags.
RUN_FIELDS = {"task": "--task", "level": "--level", "variant": "--variant"}
POLICY_FIELDS = {"image_size": "--image-size", "num_points": "--num-points"}


def dataset_layout(cfg: TrainConfig) -> DatasetLayout | None:
    """The layout of ``cfg.dataset`` (``None`` without one).

    Raises:
        ConfigError: names ``--dataset``, the directory and what is wrong with it.
    """
    if not cfg.dataset:
        return None
    try:
        return DatasetLayout.read(cfg.dataset)
    except (OSError, ValueError) as err:
        raise ConfigError(f"--dataset {cfg.dataset}: {err}") from None


def resolve_dataset(cfg: TrainConfig, explicit: Collection[str] = ()) -> TrainConfig:
    """``cfg`` with what ``cfg.dataset`` fixes: the policy's ``image_size`` and
    ``num_points``, the simulator's ``task`` / ``level`` / ``variant`` (a dataset of one),
    and ``num_demos`` (every training episode, unless given).

    Args:
        cfg: the run.
        explicit: the fields the user set (the command line's flags): one that contradicts
            the data is refused; the others take the data's values.

    Raises:
        ConfigError: a contradicting flag (named, with both values), a policy reading
            what the data lacks, or too few episodes (:func:`plan_episodes`).
    """
    layout = dataset_layout(cfg)
    if layout is None:
        return cfg
    policy_fields: dict[str, Any] = {}
    for name, value in layout.policy_fields().items():
        if name in explicit and getattr(cfg.policy, name) != value:
            raise ConfigError(_contradiction(POLICY_FIELDS[name], getattr(cfg.policy, name), value, layout))
        policy_fields[name] = value
    run_fields: dict[str, Any] = {}
    _check_suite(layout)
    suite = layout.suite or {}
    for name, flag in RUN_FIELDS.items():
        if name in explicit and suite and getattr(cfg, name) != suite.get(name):
            raise ConfigError(_contradiction(flag, getattr(cfg, name), suite.get(name), layout))
        if suite:
            run_fields[name] = suite.get(name)
    if not suite and {"task", "level"} & set(explicit):
        raise ConfigError(
            f"--task / --level: the dataset {layout.root} ({layout.source}) names no simulator "
            "of this library, so there is nothing to evaluate on; leave them out (a dataset "
            "recorded in one says so in its metadata.json's info.task / info.level)"
        )
    out = dataclasses.replace(cfg, policy=cfg.policy.replace(**policy_fields), **run_fields)
    _check_policy(out, layout)
    plan = _plan(out, layout, num_demos=out.num_demos if "num_demos" in explicit else None)
    return dataclasses.replace(out, num_demos=len(plan.train))


def check_dataset(cfg: TrainConfig) -> tuple[DatasetLayout, EpisodePlan]:
    """The layout and episode plan of ``cfg.dataset``, refusing a config that disagrees
    with the data (build it with :func:`resolve_dataset` to take the data's values).

    Raises:
        ConfigError: names the field, the config's value and the data's, or what the
            data lacks.
    """
    layout = dataset_layout(cfg)
    if layout is None:
        raise ConfigError("check_dataset: the run has no --dataset")
    for name, value in layout.policy_fields().items():
        if getattr(cfg.policy, name) != value:
            raise ConfigError(
                _contradiction(POLICY_FIELDS[name], getattr(cfg.policy, name), value, layout)
                + "; dipole_trl.train.run_data.resolve_dataset(cfg) takes the data's values"
            )
    _check_suite(layout)
    if layout.suite:
        for name, flag in RUN_FIELDS.items():
            if getattr(cfg, name) != layout.suite.get(name):
                raise ConfigError(
                    _contradiction(flag, getattr(cfg, name), layout.suite.get(name), layout)
                    + "; dipole_trl.train.run_data.resolve_dataset(cfg) takes the data's values"
                )
    _check_policy(cfg, layout)
    return layout, _plan(cfg, layout, num_demos=cfg.num_demos)


def run_episodes(cfg: TrainConfig) -> EpisodePlan:
    """The episodes the run trains and validates on (module docstring)."""
    if cfg.dataset:
        return check_dataset(cfg)[1]
    n_val = max(cfg.val_episodes, 0)
    first = cfg.num_demos
    return EpisodePlan(
        train=list(range(first)),
        val=list(range(first, first + n_val)),
        dropped={},
        val_rule=f"the {n_val} episodes after --num-demos {first}" if n_val else "",
    )


def simulator_of(cfg: TrainConfig) -> dict[str, Any] | None:
    """``{"task", "level", "variant"}`` the run is evaluated on; ``None`` for a dataset that
    names no simulator of this library (validation only)."""
    if not cfg.dataset:
        return {"task": cfg.task, "level": cfg.level, "variant": cfg.variant}
    layout = dataset_layout(cfg)
    return None if layout is None or layout.suite is None else dict(layout.suite)


def _plan(cfg: TrainConfig, layout: DatasetLayout, *, num_demos: int | None) -> EpisodePlan:
    try:
        return plan_episodes(
            layout,
            window=tuple(cfg.policy.window),
            num_demos=num_demos,
            val_episodes=cfg.val_episodes,
            val_ratio=cfg.val_ratio,
            seed=cfg.seed,
        )
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _check_suite(layout: DatasetLayout) -> None:
    """A dataset that names a simulator must fit it: the task exists, its action and
    proprioception sizes are the data's (an import's ``--task`` checked this too)."""
    if not layout.suite:
        return
    from dipole_trl.envs.make import check_task_sizes  # mujoco, only for a simulator's data

    try:
        check_task_sizes(layout.suite["task"], layout.action_dim, layout.proprio_dim)
    except (ValueError, ImportError) as err:
        raise ConfigError(
            f"--dataset {layout.root}: metadata.json info.task: {err}; a dataset evaluated "
            "in a simulator must be recorded in it"
        ) from None


def _check_policy(cfg: TrainConfig, layout: DatasetLayout) -> None:
    try:
        layout.check_policy(cfg.policy)
    except ValueError as err:
        raise ConfigError(f"--model {cfg.policy.model}: {err}") from None


def _contradiction(flag: str, got: Any, stored: Any, layout: DatasetLayout) -> str:
    return (
        f"{flag}: got {got!r}, but the dataset {Path(layout.root)} ({layout.source}) holds "
        f"{stored!r}; it comes from the data: leave {flag} out"
    )
