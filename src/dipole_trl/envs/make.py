"""``make_env``: a task name, a level and a split -> a TorchRL env that yields point clouds.

Task names: the tabletop tasks of :data:`TASKS` (``"close_box"``, ...) and the MetaWorld
tasks as ``"metaworld/<name>"`` (``"metaworld/box-close"``; needs the ``metaworld``
extra, see :mod:`dipole_trl.envs.metaworld`) and the LIBERO tasks as
``"libero/<suite>/<task>"`` or by the paper's short names (``"libero/alphabet_soup"``;
needs the ``libero`` extra, see :mod:`dipole_trl.envs.libero`).
"""

from __future__ import annotations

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


def make_sim(task: str, level: str = "L0", split: str = "iid", options: EnvOptions | None = None):
    """The simulator core of ``task`` (no TorchRL, no Gymnasium), built from ``options``."""
    options = options or EnvOptions()
    return task_class(task)(
        check_level(level),
        check_split(split),
        image_size=options.image_size,
        variant=options.variant,
        render=options.render,
        expert=options.expert,
    )


def make_base_env(
    task: str,
    level: str = "L0",
    split: str = "iid",
    options: EnvOptions | None = None,
    **kwargs,
) -> SimEnv:
    """The bare TorchRL env: RGB-D, intrinsics, extrinsics, proprio; no point cloud.

    Takes the same options as :func:`make_env` (``num_points`` and ``fps_backend`` are
    unused here).

    Raises:
        TypeError: an unknown keyword (the message lists the valid options).
        ValueError: unknown task, level, split or variant.
    """
    options = EnvOptions.from_kwargs(options, **kwargs)
    return SimEnv(make_sim(task, level, split, options), options)


def make_env(
    task: str,
    level: str = "L0",
    split: str = "iid",
    options: EnvOptions | None = None,
    **kwargs,
) -> TransformedEnv:
    """A benchmark task as a TorchRL env whose observations include the point cloud.

    Args:
        task: one of ``TASKS`` (``close_box``, ``stack_cube``, ``pick_soup``,
            ``pick_butter``, ``pick_juice``, ``pick_tomato``) or ``"metaworld/<name>"``.
        level: ``"L0"`` (placement only), ``"L1"`` (+ materials, table yaw) or ``"L2"``
            (+ camera pose).
        split: ``"iid"`` (training pools) or ``"ood"`` (held-out pools).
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
        TypeError: an unknown keyword (the message lists the valid options).
        ValueError: unknown task, level, split or variant (the message lists the valid ones).

    Examples:
        >>> from dipole_trl.envs import make_env
        >>> env = make_env("close_box", "L1", "ood", image_size=64, num_points=256, seed=0)
        >>> td = env.reset()
        >>> td["observation", "point_cloud"].shape, td["observation", "point_color"].shape
        (torch.Size([256, 3]), torch.Size([256, 3]))
    """
    base = make_base_env(task, level, split, options, **kwargs)
    transform = base.builder.point_cloud()
    return TransformedEnv(base) if transform is None else TransformedEnv(base, transform)
