"""Benchmark demonstrations on disk: one directory per task, level, observation layout and seed.

:func:`ensure_demonstrations` is the recipes' get-or-generate step: it returns the
dataset directory of a benchmark cell, generating (or completing, after an interrupted
run) its episodes with the scripted expert when fewer than asked for are stored.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from dipole_trl.data.metadata import METADATA_FILE, read_metadata

__all__ = ["dataset_dir", "ensure_demonstrations"]

logger = logging.getLogger(__name__)


def dataset_dir(
    root: str | os.PathLike,
    task: str,
    level: str,
    *,
    image_size: int,
    num_points: int,
    seed: int,
    dart_noise: float = 0.0,
    dart_steps: int = 0,
    variant: str | None = None,
) -> Path:
    """``root/<task>-<level>[-<variant>]-<S>px-<N>pts-seed<seed>-v<version>[-dart<sigma>[-first<K>]]``.

    The benchmark version is part of the name, so that demonstrations of an older
    benchmark are never mixed into a run of a newer one; so is a DART noise (``-dart5mm``
    for ``dart_noise=0.005``, ``-dart5mm-first16`` with ``dart_steps=16``), so that
    perturbed and clean demonstrations never mix; so is a layout variant (``-shuffled``).
    """
    from dipole_trl.envs.make import benchmark_version_of

    version = benchmark_version_of(task, level)
    cell = f"{task}-{level}" if variant is None else f"{task}-{level}-{variant}"
    name = f"{cell}-{image_size}px-{num_points}pts-seed{seed}-v{version}"
    if dart_noise > 0.0:
        name += f"-dart{dart_noise * 1000:g}mm"
        if dart_steps > 0:
            name += f"-first{dart_steps}"
    return Path(root) / name


def ensure_demonstrations(
    root: str | os.PathLike,
    task: str,
    level: str,
    num_episodes: int,
    *,
    image_size: int,
    num_points: int,
    seed: int = 42,
    workers: int = 1,
    progress: bool = True,
    dart_noise: float = 0.0,
    dart_steps: int = 0,
    variant: str | None = None,
) -> Path:
    """The dataset directory of a cell holding at least ``num_episodes`` expert episodes.

    Episodes are those of the demonstration stream ``seed`` (the seed rule of
    :mod:`dipole_trl.evaluation.suite`); missing ones are generated, stored ones kept.
    ``dart_noise > 0`` generates them with DART noise (:mod:`dipole_trl.data.dart`), on
    the first ``dart_steps`` steps of each episode if that is > 0. ``variant``: a layout
    or zero-shot variant of the task (e.g. ``"shuffled"``), its own directory.
    """
    path = dataset_dir(
        root,
        task,
        level,
        image_size=image_size,
        num_points=num_points,
        seed=seed,
        dart_noise=dart_noise,
        dart_steps=dart_steps,
        variant=variant,
    )
    have = read_metadata(path)["num_episodes"] if (path / METADATA_FILE).exists() else 0
    if have < num_episodes:
        from dipole_trl.data.generate import generate

        summary = generate(
            task,
            level,
            num_episodes,
            str(path),
            workers=workers,
            seed=seed,
            image_size=image_size,
            num_points=num_points,
            progress=progress,
            dart_noise=dart_noise,
            dart_steps=dart_steps,
            variant=variant,
        )
        logger.info("generated demonstrations %s", summary)
    return path
