"""``make_env``: a task name, a level and a split -> a TorchRL env that yields point clouds.

Task names: the tabletop tasks of :data:`TASKS` (``"close_box"``, ...) and the MetaWorld
tasks as ``"metaworld/<name>"`` (``"metaworld/box-close"``; needs the ``metaworld``
extra, see :mod:`dipole_trl.envs.metaworld`) and the LIBERO tasks as
``"libero/<suite>/<task>"`` or by the paper's short names (``"libero/alphabet_soup"``;
needs the ``libero`` extra, see :mod:`dipole_trl.envs.libero`).

A :class:`~dipole_trl.configs.scene.Scene` (task, level, split, variant, sizes, seed and
the suite's own options as one value) builds its env whole: ``make_env(scene)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torchrl.envs import TransformedEnv

from dipole_trl.envs.options import EnvOptions
from dipole_trl.envs.randomization import check_level, check_split
from dipole_trl.envs.tabletop import TabletopSim
from dipole_trl.envs.tasks.close_box import CloseBoxEnv
from dipole_trl.envs.tasks.pick_place import PICK_TASKS
from dipole_trl.envs.tasks.stack_cube import StackCubeEnv
from dipole_trl.envs.torchrl_env import SimEnv

__all__ = [
    "TASKS",
    "LIBERO_PREFIX",
    "METAWORLD_PREFIX",
    "benchmark_version_of",
    "check_task_sizes",
    "make_env",
    "make_base_env",
    "make_sim",
    "task_class",
]

#: The tabletop tasks: name -> simulator class.
TASKS: dict[str, type[TabletopSim]] = {
    "close_box": CloseBoxEnv,
    "stack_cube": StackCubeEnv,
    **PICK_TASKS,
}
#: Prefix of the MetaWorld task names (``"metaworld/box-close"``).
METAWORLD_PREFIX = "metaworld/"
#: Prefix of the LIBERO task names (``"libero/libero_object/0"``, ``"libero/butter"``).
LIBERO_PREFIX = "libero/"


def task_class(task: str) -> type:
    """The simulator class of ``task``; raises ``ValueError`` listing the valid tasks."""
    if task.startswith(METAWORLD_PREFIX):
        from dipole_trl.envs.metaworld import metaworld_task_class

        return metaworld_task_class(task)
    if task.startswith(LIBERO_PREFIX):
        from dipole_trl.envs.libero import libero_task_class

        return libero_task_class(task)
    if task not in TASKS:
        raise ValueError(
            f"unknown task {task!r}; valid tasks are {sorted(TASKS)}, "
            f"'{METAWORLD_PREFIX}<name>' (dipole_trl.envs.metaworld.metaworld_task_names()) "
            f"and '{LIBERO_PREFIX}<suite>/<task>' (dipole_trl.envs.libero.libero_task_names())"
        )
    return TASKS[task]


def check_task_sizes(task: str, action_dim: int | None, proprio_dim: int | None) -> None:
    """Refuses data whose action or proprioception size is not ``task``'s.

    Raises:
        ValueError: an unknown task (listing the valid ones), or a size that differs
            (naming both and what the task's vector holds).
    """
    cls = task_class(task)
    for name, got in (("action", action_dim), ("proprio", proprio_dim)):
        want = getattr(cls, f"{name}_dim")
        if got != want:
            raise ValueError(
                f"the {name} of task {task!r} has {want} dimensions "
                f"({getattr(cls, f'{name.upper()}_DOC')}), the data's has {got}"
            )


def benchmark_version_of(task: str, level: str | None = None) -> int | None:
    """The benchmark version of ``task``'s envs in this dipole_trl, ``None`` for another task.

    With a ``level``, the version of that level's episodes: the version at which they last
    changed (a task's ``LEVEL_SINCE``), so that data and results of a level that a new
    version left alone stay valid. Needs no MetaWorld install: a dataset's recorded
    version can be checked anywhere.

    Examples:
        >>> benchmark_version_of("close_box") == TASKS["close_box"].BENCHMARK_VERSION
        True
        >>> benchmark_version_of("pick_soup", "L1"), benchmark_version_of("pick_soup", "L0")
        (5, 4)
        >>> benchmark_version_of("someone_elses_task") is None
        True
    """
    if task.startswith(METAWORLD_PREFIX):
        from dipole_trl.envs.metaworld.sim import MetaWorldSim

        return MetaWorldSim.BENCHMARK_VERSION
    if task.startswith(LIBERO_PREFIX):
        from dipole_trl.envs.libero.sim import LiberoSim

        return LiberoSim.BENCHMARK_VERSION
    cls = TASKS.get(task)
    if cls is None:
        return None
    return int(cls.LEVEL_SINCE.get(level, cls.BENCHMARK_VERSION))


#: The fields of a scene that are env options (``EnvOptions``) rather than its cell.
_SCENE_ENV_FIELDS = ("image_size", "num_points", "seed", "variant")


def _unpack(task, level, split, kwargs) -> tuple[str, str, str, Mapping[str, Any], dict]:
    """``(task, level, split, suite options, env options)`` of a task name or a scene.

    A scene (anything with a ``task`` and ``options``, as
    :class:`~dipole_trl.configs.scene.Scene`; read, not imported: the configuration layer
    stands above the envs) brings its level, split, sizes, seed and variant: repeating
    one as an argument is refused, other env options (``render``, ``expert``, ...) join.
    """
    if isinstance(task, str):
        return task, level or "L0", split or "iid", {}, kwargs
    scene = task
    given = [n for n, v in (("level", level), ("split", split)) if v is not None]
    given += sorted(set(kwargs) & set(_SCENE_ENV_FIELDS))
    if given:
        raise TypeError(
            f"make_env(scene): the scene holds {given}; change them with scene.replace(...)"
        )
    fields = {name: getattr(scene, name) for name in _SCENE_ENV_FIELDS}
    return scene.task, scene.level, scene.split, dict(scene.options), {**fields, **kwargs}


def make_sim(
    task: str,
    level: str = "L0",
    split: str = "iid",
    options: EnvOptions | None = None,
    suite_options: Mapping[str, Any] | None = None,
):
    """The simulator core of ``task`` (no TorchRL, no Gymnasium), built from ``options``.

    ``suite_options``: the suite's own options (a scene's ``options``), passed to its
    simulator class as keyword arguments; each must be one the class declares in
    ``SCENE_OPTIONS`` (:mod:`dipole_trl.configs.scene` says how a suite adds its own).

    Raises:
        TypeError: a suite option the task's suite does not declare (the valid ones listed).
    """
    options = options or EnvOptions()
    cls = task_class(task)
    suite_options = dict(suite_options or {})
    declared = dict(getattr(cls, "SCENE_OPTIONS", {}))
    unknown = sorted(set(suite_options) - set(declared))
    if unknown:
        raise TypeError(
            f"scene option {unknown[0]!r} is not one of task {task!r}; its suite takes "
            f"{sorted(declared)}"
        )
    return cls(
        check_level(level),
        check_split(split),
        image_size=options.image_size,
        variant=options.variant,
        render=options.render,
        expert=options.expert,
        **suite_options,
    )


def make_base_env(
    task,
    level: str | None = None,
    split: str | None = None,
    options: EnvOptions | None = None,
    **kwargs,
) -> SimEnv:
    """The bare TorchRL env: RGB-D, intrinsics, extrinsics, proprio; no point cloud.

    Takes the same arguments as :func:`make_env`, a scene included (``num_points`` and
    ``fps_backend`` are unused here).

    Raises:
        TypeError: an unknown keyword (the message lists the valid options).
        ValueError: unknown task, level, split or variant.
    """
    task, level, split, suite_options, kwargs = _unpack(task, level, split, kwargs)
    options = EnvOptions.from_kwargs(options, **kwargs)
    return SimEnv(make_sim(task, level, split, options, suite_options), options)


def make_env(
    task,
    level: str | None = None,
    split: str | None = None,
    options: EnvOptions | None = None,
    **kwargs,
) -> TransformedEnv:
    """A benchmark task as a TorchRL env whose observations include the point cloud.

    Args:
        task: one of ``TASKS`` (``close_box``, ``stack_cube``, ``pick_soup``,
            ``pick_butter``, ``pick_juice``, ``pick_tomato``) or ``"metaworld/<name>"``;
            or a :class:`~dipole_trl.configs.scene.Scene`, which brings the level, split,
            variant, sizes, seed and the suite's own options (then pass none of those).
        level: ``"L0"`` (default; placement only), ``"L1"`` (+ materials, table yaw) or
            ``"L2"`` (+ camera pose).
        split: ``"iid"`` (default; training pools) or ``"ood"`` (held-out pools).
        options: an :class:`~dipole_trl.envs.options.EnvOptions` (default: its defaults).

    Keyword Args:
        **kwargs: fields of :class:`~dipole_trl.envs.options.EnvOptions` replacing those
            of ``options``: ``image_size``, ``num_points``, ``seed``, ``variant``,
            ``render``, ``expert``, ``episode_offset``, ``episode_stride``,
            ``end_on_success``, ``fps_backend``, ``device``.

    Returns:
        ``TransformedEnv(SimEnv, DepthToPointCloud)``; per step ``rgb`` uint8
        [3, H, W], ``depth`` [H, W], ``intrinsics`` [3, 3], ``extrinsics`` [4, 4],
        ``proprio`` [Dp], ``point_cloud`` [N, 3] (world frame, cropped to the task's
        workspace), ``point_color`` [N, 3] (the RGB of each point's pixel, float 0..1),
        action [Da], ``success`` in the done spec. Without a camera (``render=False``)
        or with ``num_points=0`` there is no point cloud and no point colour.

    Raises:
        TypeError: an unknown keyword (the message lists the valid options), a scene
            field repeated as an argument, or a scene option its suite does not take.
        ValueError: unknown task, level, split or variant (the message lists the valid ones).

    Examples:
        >>> from dipole_trl.envs import make_env
        >>> env = make_env("close_box", "L1", "ood", image_size=64, num_points=256, seed=0)
        >>> td = env.reset()
        >>> td["observation", "point_cloud"].shape, td["observation", "point_color"].shape
        (torch.Size([256, 3]), torch.Size([256, 3]))
        >>> from dipole_trl.configs.scene import Scene
        >>> env = make_env(Scene("close_box", "L1", "ood", image_size=64, num_points=256, seed=0))
        >>> env.reset()["observation", "point_cloud"].shape
        torch.Size([256, 3])
    """
    base = make_base_env(task, level, split, options, **kwargs)
    transform = base.builder.point_cloud()
    return TransformedEnv(base) if transform is None else TransformedEnv(base, transform)
