"""Batched evaluation envs: disjoint episodes of one seeded stream.

:func:`make_eval_env` steps ``K`` benchmark envs as one batch; sub-env ``i`` plays
episodes ``i, i + K, i + 2K, ...`` of the stream seeded with ``seed``. Its observations
sit at the stock keys (``("observation", name)`` ``[K, ...]``, the current frame): the
evaluation's lockstep loop keeps the observation history in its
:class:`~dipole_trl.executor.EpisodeExecutor`, as the robot runner does. Asked for
``n_obs_steps``, the env stacks the history itself with TorchRL's ``CatFrames``, in place
(``("observation", name)`` ``[K, To, ...]``), padded at reset by repeating the first
frame (Diffusion Policy's convention)::

    env step         reset   1      2      3     (To = 3)
    history slot 0    o0     o0     o0     o1
    history slot 1    o0     o0     o1     o2
    history slot 2    o0     o1     o2     o3    (the current frame)

That is what a TorchRL actor wrapper reads as it is (:func:`make_policy_env`, the
``Collector`` path of :func:`~dipole_trl.evaluation.evaluate`); in-place ``CatFrames``
holds through staggered partial resets (``tests/test_eval.py``).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.envs import (
    CatFrames,
    Compose,
    EnvBase,
    InitTracker,
    ParallelEnv,
    SerialEnv,
    StepCounter,
    TransformedEnv,
    UnsqueezeTransform,
)

from dipole_trl.configs.scene import Scene, SceneOptions
from dipole_trl.envs import make_base_env, make_env
from dipole_trl.envs.core import EVAL_STREAM_OFFSET
from dipole_trl.keys import (
    OBS_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
    PROPRIO_KEY,
    RGB_KEY,
    STEP_COUNT_KEY,
)

__all__ = [
    "EVAL_SEED",
    "EVAL_STREAM_OFFSET",
    "HISTORY_CANDIDATES",
    "STEP_COUNT_KEY",
    "make_eval_env",
    "make_policy_env",
]

#: The default evaluation stream: that of the default seed 42.
EVAL_SEED = EVAL_STREAM_OFFSET + 42
#: Observations stacked by default (those present in the env are kept).
HISTORY_CANDIDATES: tuple[NestedKey, ...] = (RGB_KEY, POINT_CLOUD_KEY, POINT_COLOR_KEY, PROPRIO_KEY)


class _KeepsThreadCount:
    """A batched env whose ``close()`` leaves this process's torch thread count as it was
    when the env was made.

    TorchRL 0.15's batched-env ``close()`` adds the number of sub-envs to the thread count
    (to undo what ``ParallelEnv`` takes at start), also for ``SerialEnv``, which takes
    nothing: a caller's ``torch.set_num_threads(1)`` would end at 1 + K after an
    evaluation, and the next evaluation's numbers would change with it.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.__dict__["_threads_at_make"] = torch.get_num_threads()

    def close(self, *, raise_if_closed: bool = True) -> None:
        try:
            super().close(raise_if_closed=raise_if_closed)
        finally:
            torch.set_num_threads(self.__dict__["_threads_at_make"])


class _SerialEvalEnv(_KeepsThreadCount, SerialEnv):
    pass


class _ParallelEvalEnv(_KeepsThreadCount, ParallelEnv):
    pass


def _make_sub_env(
    scene: Scene,
    *,
    episode_offset: int,
    episode_stride: int,
    render: bool,
    expert: bool,
    end_on_success: bool,
    device: str | torch.device,
) -> EnvBase:
    """One sub-env of ``scene`` (module level, so that ``ParallelEnv`` workers can pickle it)."""
    common = dict(
        expert=expert,
        episode_offset=episode_offset,
        episode_stride=episode_stride,
        end_on_success=end_on_success,
        device=device,
    )
    if render:
        return make_env(scene, **common)
    # no camera at all: the blind baseline observes nothing
    return make_base_env(scene, render=False, **common)


def _history_transforms(env: EnvBase, keys: Sequence[NestedKey], n_obs_steps: int) -> list:
    """UnsqueezeTransform + in-place CatFrames per key: ``[*B, ...]`` -> ``[*B, To, ...]``."""
    spec = env.observation_spec
    out = []
    for key in keys:
        dim = -(spec[key].ndim - env.batch_dims + 1)  # stack before the frame's own dims
        out.append(UnsqueezeTransform(dim, in_keys=[key], out_keys=[key]))
        out.append(CatFrames(n_obs_steps, dim=dim, in_keys=[key], padding="same"))
    return out


def make_eval_env(
    task: str | Scene,
    level: str | None = None,
    split: str | None = None,
    *,
    num_envs: int = 10,
    n_obs_steps: int | None = None,
    image_size: int | None = None,
    num_points: int | None = None,
    seed: int | None = None,
    parallel: bool = False,
    variant: str | None = None,
    history_keys: Sequence[NestedKey] | None = None,
    max_steps: int | None = None,
    render: bool = True,
    expert: bool = False,
    end_on_success: bool = True,
    device: str | torch.device = "cpu",
    scene_options: SceneOptions = (),
) -> TransformedEnv:
    """A batch of ``num_envs`` benchmark envs playing disjoint episodes of one scene.

    The scene is a :class:`~dipole_trl.configs.scene.Scene` (``make_eval_env(scene,
    num_envs=K)``: its seed is the episode stream played), or the loose ``task, level,
    split`` (defaults ``"L0"``, ``"iid"``) with ``image_size`` (84), ``num_points`` (512),
    ``seed`` (:data:`EVAL_SEED`), ``variant`` and ``scene_options``.

    Sub-env ``i`` is ``make_env(task, level, split, seed=seed, episode_offset=i,
    episode_stride=num_envs)``: it plays episodes ``i, i + K, i + 2K, ...`` of the seeded
    stream, so the batch plays episodes ``0, 1, 2, ...`` without repeating one, whatever
    order they finish in. Transforms on the batch: :class:`~torchrl.envs.InitTracker`
    (``"is_init"``, for :class:`~torchrl.modules.MultiStepActorWrapper`),
    :class:`~torchrl.envs.StepCounter` (``"step_count"``, truncation at ``max_steps``),
    and, given ``n_obs_steps``, for every history key a :class:`~torchrl.envs.CatFrames`
    stacking the last ``To`` frames at the key itself (after a reset: the first frame
    repeated, Diffusion Policy's convention)::

        n_obs_steps=None                       n_obs_steps=To
        ("observation", "rgb")  uint8 [K, 3, H, W]    [K, To, 3, H, W]  frames t-To+1 .. t
        ("observation", "point_cloud")  [K, N, 3]     [K, To, N, 3]
        ("observation", "proprio")      [K, 9]        [K, To, 9]
        "is_init", "step_count", "done", "success", ...                 [K, 1]

    Args:
        task, level, split: as in :func:`dipole_trl.envs.make_env` (a scene included).

    Keyword Args:
        num_envs: ``K`` sub-envs.
        n_obs_steps: ``To`` frames of history stacked by the env (what TorchRL's actor
            wrappers read); ``None`` (default): the current frame only, as the
            evaluation's :class:`~dipole_trl.executor.EpisodeExecutor` keeps the history.
        image_size, num_points: observation sizes (the policy's).
        seed: seeds the episode stream (default :data:`EVAL_SEED`).
        parallel: ``ParallelEnv`` (one process per sub-env; scripts need an
            ``if __name__ == "__main__":`` guard) instead of ``SerialEnv``.
        variant: a zero-shot variant of :data:`dipole_trl.envs.VARIANTS`.
        history_keys: observations to stack (default: those of
            :data:`HISTORY_CANDIDATES` that the env yields); each must be one of the env.
        max_steps: truncate episodes after this many steps (default: the task's own
            ``MAX_STEPS``).
        render: ``False`` builds camera-less envs (proprio only; the blind baseline).
        expert: also yield ``"expert_action"`` and ``"episode_index"``.
        end_on_success: ``True`` (default) ends an episode at its first success;
            ``False`` plays every episode to the time limit with ``success`` latched at
            its first success. Both count the same successes and lengths; ending early
            costs fewer steps, and :func:`~dipole_trl.evaluation.evaluate` keeps the
            batch in lockstep either way (sub-envs that finish inside a chunk wait for
            its end to reset).
        device: torch device of the envs.
        scene_options: the suite's own options (``Scene.options``) of a loose call.

    Examples:
        >>> env = make_eval_env("close_box", num_envs=2, n_obs_steps=2, image_size=32,
        ...                     num_points=64)
        >>> td = env.reset()
        >>> td["observation", "rgb"].shape
        torch.Size([2, 2, 3, 32, 32])
        >>> bool((td["observation", "rgb"][:, 0] == td["observation", "rgb"][:, 1]).all())
        True
    """
    if num_envs < 1 or (n_obs_steps is not None and n_obs_steps < 1):
        raise ValueError(
            f"num_envs / n_obs_steps: got {num_envs} / {n_obs_steps}, expected both >= 1"
        )
    loose = dict(
        level=level, split=split, image_size=image_size, num_points=num_points, seed=seed,
        variant=variant, options=scene_options or None,
    )  # fmt: skip
    if isinstance(task, Scene):
        given = sorted(k for k, v in loose.items() if v is not None)
        if given:
            raise TypeError(f"make_eval_env(scene): the scene holds {given}; use scene.replace(...)")
        scene = task
    else:
        defaults = dict(level="L0", split="iid", image_size=84, num_points=512, seed=EVAL_SEED)
        scene = Scene(task, **{**defaults, **{k: v for k, v in loose.items() if v is not None}})
    factories = [
        functools.partial(
            _make_sub_env,
            scene,
            episode_offset=i,
            episode_stride=num_envs,
            render=render,
            expert=expert,
            end_on_success=end_on_success,
            device=device,
        )
        for i in range(num_envs)
    ]
    batched = (_ParallelEvalEnv if parallel else _SerialEvalEnv)(num_envs, factories)
    spec = batched.observation_spec
    if history_keys is None:
        history_keys = [k for k in HISTORY_CANDIDATES if k in spec.keys(True, True)]
    else:
        missing = [k for k in history_keys if k not in spec.keys(True, True)]
        if missing:
            present = sorted(str(k) for k in spec.keys(True, True))
            raise KeyError(
                f"history_keys {missing} are not observations of the env; it has {present}"
            )
    transforms = [InitTracker(), StepCounter(max_steps)]
    if n_obs_steps is not None:
        transforms += _history_transforms(batched, list(history_keys), n_obs_steps)
    return TransformedEnv(batched, Compose(*transforms))


def make_policy_env(
    task: str,
    policy: TensorDictModuleBase,
    level: str = "L0",
    split: str = "iid",
    *,
    num_envs: int = 1,
    seed: int = EVAL_SEED,
    **kwargs,
) -> TransformedEnv:
    """A benchmark env whose observations a policy reads as they are: ``[K, To, ...]`` at its keys.

    :func:`make_eval_env` at the policy's observation layout (``image_size``,
    ``num_points``) with its observation history (``To = n_obs_steps``) written in place
    by TorchRL's ``CatFrames`` at the keys the policy reads, and an
    :class:`~torchrl.envs.InitTracker`: a TorchRL actor wrapper runs on it as is,
    ``MultiStepActorWrapper(policy, n_steps=policy.n_action_steps)`` included. Sub-envs
    that reset at different steps keep their own histories (``tests/test_eval.py``).

    Args:
        task: as in :func:`dipole_trl.envs.make_env`.
        policy: a :class:`~dipole_trl.policy.DiffusionPolicy` (anything with a
            ``config`` :class:`~dipole_trl.configs.policy.PolicyConfig` and ``in_keys``).
        level, split: as in :func:`dipole_trl.envs.make_env`.

    Keyword Args:
        num_envs: ``K`` sub-envs (a batched env even at 1: the actor wrapper needs a batch).
        seed: the episode stream (default :data:`EVAL_SEED`).
        **kwargs: other keywords of :func:`make_eval_env` (``max_steps``, ``variant``, ...).

    Examples:
        >>> from torchrl.modules import MultiStepActorWrapper
        >>> from dipole_trl import make_policy
        >>> policy = make_policy("pc_dp3", action_dim=9, proprio_dim=9, num_points=64,
        ...                      image_size=32, down_dims=(16, 32, 64), num_inference_steps=2)
        >>> env = make_policy_env("close_box", policy)
        >>> actor = MultiStepActorWrapper(policy.eval(), n_steps=policy.n_action_steps)
        >>> env.rollout(6, actor)["action"].shape
        torch.Size([1, 6, 9])
    """
    config = policy.config
    observed = [k for k in policy.in_keys if isinstance(k, tuple) and k[0] == OBS_KEY]
    return make_eval_env(
        task,
        level,
        split,
        num_envs=num_envs,
        n_obs_steps=config.n_obs_steps,
        image_size=config.image_size,
        num_points=config.num_points,
        seed=seed,
        history_keys=observed,
        **kwargs,
    )
