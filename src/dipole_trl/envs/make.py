"""``make_env``: a task name, a level and a split -> a TorchRL env that yields point clouds."""

from __future__ import annotations

import torch
from torchrl.envs import TransformedEnv

from dipole_trl.envs.base import VARIANTS, TabletopEnv
from dipole_trl.envs.randomization import check_level, check_split
from dipole_trl.envs.tasks.close_box import CloseBoxEnv
from dipole_trl.envs.tasks.stack_cube import StackCubeEnv
from dipole_trl.keys import POINT_CLOUD_KEY
from dipole_trl.transforms import DepthToPointCloud

__all__ = ["TASKS", "make_env", "make_base_env", "task_class"]

TASKS: dict[str, type[TabletopEnv]] = {
    "close_box": CloseBoxEnv,
    "stack_cube": StackCubeEnv,
}
try:  # the pick-and-place family registers itself once it is importable
    from dipole_trl.envs.tasks.pick_place import PICK_TASKS

    TASKS.update(PICK_TASKS)
except ImportError:  # pragma: no cover
    pass


def task_class(task: str) -> type[TabletopEnv]:
    """The env class of ``task``; raises ``ValueError`` listing the valid tasks."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid tasks are {sorted(TASKS)}")
    return TASKS[task]


def make_base_env(
    task: str,
    level: str = "L0",
    split: str = "iid",
    *,
    image_size: int = 256,
    seed: int | None = None,
    variant: str | None = None,
    render: bool = True,
    expert: bool = False,
    episode_offset: int = 0,
    episode_stride: int = 1,
    end_on_success: bool = True,
    device: str | torch.device = "cpu",
) -> TabletopEnv:
    """The bare MuJoCo env (RGB-D, intrinsics, extrinsics, proprio; no point cloud)."""
    cls = task_class(task)
    return cls(
        check_level(level),
        check_split(split),
        image_size=image_size,
        seed=seed,
        variant=variant,
        render=render,
        expert=expert,
        episode_offset=episode_offset,
        episode_stride=episode_stride,
        end_on_success=end_on_success,
        device=device,
    )


def make_env(
    task: str,
    level: str = "L0",
    split: str = "iid",
    *,
    image_size: int = 256,
    num_points: int = 4096,
    seed: int | None = None,
    variant: str | None = None,
    expert: bool = False,
    episode_offset: int = 0,
    episode_stride: int = 1,
    end_on_success: bool = True,
    fps_backend: str = "auto",
    device: str | torch.device = "cpu",
) -> TransformedEnv:
    """A benchmark task as a TorchRL env whose observations include the point cloud.

    Args:
        task: one of ``TASKS``: ``close_box``, ``stack_cube``, ``pick_soup``,
            ``pick_butter``, ``pick_juice``, ``pick_tomato``.
        level: ``"L0"`` (placement only), ``"L1"`` (+ materials, table yaw) or ``"L2"``
            (+ camera pose).
        split: ``"iid"`` (training pools) or ``"ood"`` (held-out pools).

    Keyword Args:
        image_size: side of the square RGB-D frames (paper: 256).
        num_points: ``N`` points of ``("observation", "point_cloud")`` (paper: 4,096).
        seed: seeds the episode stream and the point sampler (``None``: entropy).
        variant: a zero-shot variant, one of ``VARIANTS`` (``bowl``, ``cup``,
            ``drawer`` for pick tasks; ``light``, ``unseen_region`` for every task).
        expert: also yield the scripted expert's next action as ``"expert_action"`` and
            the episode index as ``"episode_index"``.
        episode_offset, episode_stride: which episodes of the seeded stream this env
            plays (index ``offset + k * stride``; see :class:`TabletopEnv`).
        end_on_success: end an episode at its first success (``False``: play it to the
            time limit with ``success`` latched; see :class:`TabletopEnv`).
        fps_backend: farthest point sampling backend of :class:`DepthToPointCloud`.
        device: torch device of the tensordicts.

    Returns:
        ``TransformedEnv(TabletopEnv, DepthToPointCloud)``; per step ``rgb`` uint8
        [3, H, W], ``depth`` [H, W], ``intrinsics`` [3, 3], ``extrinsics`` [4, 4],
        ``proprio`` [9], ``point_cloud`` [N, 3] (world frame, cropped to the task's
        ``WORKSPACE``), action [9], ``success`` in the done spec.

    Raises:
        ValueError: unknown task, level, split or variant (the message lists the valid ones).

    Examples:
        >>> from dipole_trl.envs import make_env
        >>> env = make_env("close_box", "L1", "ood", image_size=64, num_points=256, seed=0)
        >>> td = env.reset()
        >>> td["observation", "point_cloud"].shape
        torch.Size([256, 3])
    """
    if variant is not None and variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid variants are {list(VARIANTS)}")
    base = make_base_env(
        task,
        level,
        split,
        image_size=image_size,
        seed=seed,
        variant=variant,
        expert=expert,
        episode_offset=episode_offset,
        episode_stride=episode_stride,
        end_on_success=end_on_success,
        device=device,
    )
    transform = DepthToPointCloud(
        num_points,
        workspace=base.WORKSPACE,
        out_key=POINT_CLOUD_KEY,
        fps_backend=fps_backend,
        on_empty="zeros",
        seed=seed,
    )
    return TransformedEnv(base, transform)
