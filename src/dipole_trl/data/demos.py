"""Benchmark demonstrations on disk: one directory per scene (task, level, variant, sizes, seed).

:func:`ensure_demonstrations` is the recipes' get-or-generate step: it returns the
dataset directory of a benchmark cell, generating (or completing, after an interrupted
run) its episodes with the scripted expert when fewer than asked for are stored. Both
functions take the cell as a :class:`~dipole_trl.configs.scene.Scene` (what the training
job passes), or as the loose ``task, level, image_size=, num_points=, seed=, variant=``
of earlier callers; the directory is the same either way.

Examples:
    >>> from dipole_trl.configs.scene import Scene
    >>> scene = Scene("pick_soup", variant="shuffled", image_size=64, num_points=256, seed=42)
    >>> dataset_dir("data", scene).name
    'pick_soup-L0-shuffled-64px-256pts-seed42-v4'
    >>> dataset_dir("data", "pick_soup", "L0", image_size=64, num_points=256, seed=42,
    ...             variant="shuffled") == dataset_dir("data", scene)
    True
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from dipole_trl.configs.scene import Scene
from dipole_trl.data.metadata import METADATA_FILE, read_metadata

__all__ = ["dataset_dir", "ensure_demonstrations", "scene_of"]

logger = logging.getLogger(__name__)


def scene_of(
    task: str | Scene,
    level: str | None = None,
    *,
    image_size: int | None = None,
    num_points: int | None = None,
    seed: int | None = None,
    variant: str | None = None,
    split: str | None = None,
) -> Scene:
    """``task`` if it is a :class:`Scene` (then no other argument may be given), else the
    scene of the loose arguments (``image_size`` and ``num_points`` required, ``seed``
    42 by default, split ``"iid"``).

    Raises:
        TypeError: a scene together with a field of its own, or a loose call without the
            observation sizes.
    """
    loose = dict(
        level=level, image_size=image_size, num_points=num_points, seed=seed, variant=variant,
        split=split,
    )  # fmt: skip
    if isinstance(task, Scene):
        given = sorted(k for k, v in loose.items() if v is not None)
        if given:
            raise TypeError(f"a Scene holds {given}; change them with scene.replace(...)")
        return task
    if image_size is None or num_points is None:
        raise TypeError(f"{task!r}: image_size and num_points are required (or pass a Scene)")
    return Scene(task, **{k: v for k, v in loose.items() if v is not None})


def dataset_dir(
    root: str | os.PathLike,
    task: str | Scene,
    level: str | None = None,
    *,
    image_size: int | None = None,
    num_points: int | None = None,
    seed: int | None = None,
    dart_noise: float = 0.0,
    dart_steps: int = 0,
    variant: str | None = None,
) -> Path:
    """``root/<task>-<level>[-<variant>]-<S>px-<N>pts-seed<seed>-v<version>[-dart<sigma>[-first<K>]]``.

    The benchmark version is part of the name, so that demonstrations of an older
    benchmark are never mixed into a run of a newer one; so is a DART noise (``-dart5mm``
    for ``dart_noise=0.005``, ``-dart5mm-first16`` with ``dart_steps=16``), so that
    perturbed and clean demonstrations never mix; so is a layout variant (``-shuffled``)
    and a scene's suite options (``-<name><value>`` each, after the variant; none today).
    ``task`` is a :class:`Scene` or a task name with the loose fields (:func:`scene_of`).
    """
    from dipole_trl.envs.make import benchmark_version_of

    scene = scene_of(
        task, level, image_size=image_size, num_points=num_points, seed=seed, variant=variant
    )
    version = benchmark_version_of(scene.task, scene.level)
    cell = f"{scene.task}-{scene.level}"
    if scene.variant is not None:
        cell += f"-{scene.variant}"
    cell += "".join(f"-{name}{value}" for name, value in scene.options)
    name = f"{cell}-{scene.image_size}px-{scene.num_points}pts-seed{scene.seed}-v{version}"
    if dart_noise > 0.0:
        name += f"-dart{dart_noise * 1000:g}mm"
        if dart_steps > 0:
            name += f"-first{dart_steps}"
    return Path(root) / name


def ensure_demonstrations(
    root: str | os.PathLike,
    task: str | Scene,
    level: str | int | None = None,
    num_episodes: int | None = None,
    *,
    image_size: int | None = None,
    num_points: int | None = None,
    seed: int | None = None,
    workers: int = 1,
    progress: bool = True,
    dart_noise: float = 0.0,
    dart_steps: int = 0,
    variant: str | None = None,
) -> Path:
    """The dataset directory of a cell holding at least ``num_episodes`` expert episodes.

    ``ensure_demonstrations(root, scene, num_episodes)``, or with the loose fields
    ``ensure_demonstrations(root, task, level, num_episodes, image_size=..., ...)``.
    Episodes are those of the demonstration stream ``scene.seed`` (the seed rule of
    :mod:`dipole_trl.evaluation.suite`); missing ones are generated, stored ones kept.
    ``dart_noise > 0`` generates them with DART noise (:mod:`dipole_trl.data.dart`), on
    the first ``dart_steps`` steps of each episode if that is > 0. A scene's variant
    (e.g. ``"shuffled"``) and suite options have their own directory.
    """
    if isinstance(task, Scene) and num_episodes is None and isinstance(level, int):
        level, num_episodes = None, level  # ensure_demonstrations(root, scene, n)
    if num_episodes is None:
        raise TypeError("ensure_demonstrations: num_episodes is required")
    scene = scene_of(
        task, level, image_size=image_size, num_points=num_points, seed=seed, variant=variant
    )
    path = dataset_dir(root, scene, dart_noise=dart_noise, dart_steps=dart_steps)
    have = read_metadata(path)["num_episodes"] if (path / METADATA_FILE).exists() else 0
    if have < num_episodes:
        from dipole_trl.data.generate import generate

        summary = generate(
            scene,
            episodes=num_episodes,
            out=str(path),
            workers=workers,
            progress=progress,
            dart_noise=dart_noise,
            dart_steps=dart_steps,
        )
        logger.info("generated demonstrations %s", summary)
    return path
