"""Closed-loop evaluation of a policy in lockstep chunks, counting exact trials.

:func:`evaluate` steps :func:`~dipole_trl.evaluation.batched_env.make_eval_env`'s batch through
an :class:`~dipole_trl.executor.EpisodeExecutor` (the observation history and the chunk
execution the robot runner uses too): at every chunk boundary the policy predicts for the
whole batch, the next ``Ta`` steps execute the chunk, and a sub-env whose episode ends
inside a chunk waits, unstepped, for the boundary to reset (timing below). Episode ``k``
of the stream is sub-env ``k mod K``'s ``k // K``-th episode; episodes
``0 .. num_trials - 1`` are counted, each once, at their first done, so the set of trials
depends only on ``seed`` and ``num_trials``::

    step            0 1 2 3 4 5 6 7 8 9 ...    (Ta = 4, mode="plain")
    policy call     ^       ^       ^          one call, whole batch, at each boundary
    sub-env 0       a a a a a a a a a a        episode 0 plays on
    sub-env 1       a a a a a a . . a a        episode 1 ends at step 5, parked (.),
                                    ^          episode 1 + K starts at the boundary

With ``mode="ensemble"`` every step is a boundary; with ``mode="async"`` the boundaries
are the switches between chunks.

``loop="collector"`` runs the same episodes through TorchRL's own pieces instead: a
:class:`~torchrl.collectors.Collector` stepping the batch (its history stacked in place
by ``CatFrames``) with a :class:`~torchrl.modules.MultiStepActorWrapper` executing the
chunks: the test of the TorchRL contract. It counts the same episodes (tested); a
finished sub-env resets at once there, so after resets at different steps the policy is
queried on sub-batches (more, smaller calls).

The two loops and the count of episodes are in ``loops.py``; this module builds the env
and the executor, runs a loop with the policy's state saved and restored, and reports.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Mapping
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase

from dipole_trl.evaluation.batched_env import EVAL_SEED, make_eval_env
from dipole_trl.evaluation.loops import _run, _run_collector
from dipole_trl.executor import CHUNK_MODES, ChunkMode, EpisodeExecutor
from dipole_trl.keys import OBS_KEY
from dipole_trl.modules.condition import MaskedModality

__all__ = ["LOOPS", "MaskedModality", "evaluate"]

#: how :func:`evaluate` steps the batch: its own lockstep chunks, or a TorchRL Collector
LOOPS = ("lockstep", "collector")

logger = logging.getLogger(__name__)

_VIDEO_FPS = 20  # the tasks' control rate (CONTROL_DT = 0.05 s)


def _write_videos(
    videos: Mapping[int, np.ndarray], video_dir: str | os.PathLike, stem: str
) -> list[str]:
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (the mp4 writer's backend)
    except ImportError as err:  # pragma: no cover
        raise ImportError(
            "writing mp4 videos needs imageio and imageio-ffmpeg: pip install imageio-ffmpeg"
        ) from err
    Path(video_dir).mkdir(parents=True, exist_ok=True)
    paths = []
    for episode, frames in sorted(videos.items()):
        path = str(Path(video_dir) / f"{stem}_ep{episode:03d}.mp4")
        imageio.mimwrite(path, frames, fps=_VIDEO_FPS, macro_block_size=1)
        paths.append(path)
    return paths


def _policy_device(module: torch.nn.Module) -> torch.device | None:
    param = next(iter(module.parameters()), None)
    return None if param is None else param.device


def evaluate(
    policy: TensorDictModuleBase,
    *,
    task: str,
    level: str = "L0",
    split: str = "iid",
    num_trials: int = 100,
    num_envs: int = 10,
    seed: int = EVAL_SEED,
    masked_modality: MaskedModality = "none",
    parallel: bool = False,
    video_dir: str | os.PathLike | None = None,
    num_videos: int = 0,
    progress: bool = True,
    max_steps: int | None = None,
    variant: str | None = None,
    n_obs_steps: int | None = None,
    n_action_steps: int | None = None,
    image_size: int | None = None,
    num_points: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    loop: Literal["lockstep", "collector"] = "lockstep",
    mode: ChunkMode = "plain",
    ensemble_decay: float = 0.01,
    replan_margin: int | None = None,
) -> dict[str, Any]:
    """Success rate of ``policy`` over episodes ``0 .. num_trials - 1`` of a seeded stream.

    The policy runs closed loop on :func:`make_eval_env`'s batch, in lockstep chunks
    through an :class:`~dipole_trl.executor.EpisodeExecutor` (module docstring): at
    every chunk boundary it predicts ``"action_chunk"`` ``[K, Ta, Da]`` for the whole
    batch, and the next ``n_action_steps`` steps execute it (``mode="plain"``); a sub-env
    whose episode ends inside a chunk is parked, unstepped, until the boundary, where it
    starts its next episode. Each episode counts once, at its first
    done; success is its ``"success"`` flag there. During the run the policy is in eval
    mode, inside ``policy.masked(masked_modality)``, on the device it is on (only its
    inputs move there; the envs step on the CPU), and torch's RNG is forked and seeded
    with ``seed``; all three are restored afterwards.

    Args:
        policy: a :class:`~dipole_trl.policy.DiffusionPolicy`, or any TensorDict module
            writing ``"action_chunk"`` ``[*B, Ta, Da]`` (or ``"action_pred"``
            ``[*B, T, Da]``) from the keys it reads (its ``("observation", ...)`` keys as a
            history ``[*B, To, ...]``, the others as the env gives them).

    Keyword Args:
        task, level, split: the benchmark cell.
        num_trials: episodes counted.
        num_envs: sub-envs stepped as one batch (``min(num_envs, num_trials)`` are built).
        seed: the episode stream and the sampling noise (default :data:`EVAL_SEED`, the
            evaluation stream of seed 42; :mod:`~dipole_trl.evaluation.suite` gives the rule).
        masked_modality: ``"rgb"``, ``"point_cloud"`` (or ``"both"``) zeroes that
            modality's feature (the paper's masking evaluation) through
            ``policy.masked``.
        parallel: sub-envs in worker processes (``ParallelEnv``).
        video_dir, num_videos: write the RGB frames of episodes ``0 .. num_videos - 1``
            to ``video_dir/<task>_<level>_<split>_<masking>_ep<k>.mp4``.
        progress: a tqdm bar with ETA.
        max_steps: truncate episodes here (default: the task's ``MAX_STEPS``).
        variant: a zero-shot variant.
        n_obs_steps, n_action_steps, image_size, num_points: default to
            ``policy.config`` (needed for a policy without a config).
        env_kwargs: more keyword arguments of :func:`make_eval_env` (e.g.
            ``{"expert": True}`` for a policy reading ``"expert_action"``). A fresh env
            is built for every call, so that every call plays the same episodes.
        loop: ``"lockstep"`` (default: whole-batch policy calls, module docstring) or
            ``"collector"`` (a TorchRL ``Collector`` with ``MultiStepActorWrapper``, as a
            TorchRL pipeline would run it); both count the same episodes.
        mode: the chunk transitions of the executor (``"plain"``, ``"ensemble"``,
            ``"async"``: :mod:`dipole_trl.executor`), the robot runner's ``mode``;
            ``"ensemble"`` and ``"async"`` need the policy's ``horizon`` and
            ``"action_pred"``, and the lockstep loop.
        ensemble_decay, replan_margin: of ``"ensemble"`` / ``"async"``, as in
            :class:`~dipole_trl.executor.EpisodeExecutor`.

    Returns:
        ``{"task", "level", "split", "variant", "masked", "trials",
        "successes", "success_rate", "mean_episode_length", "seconds"}`` (plus
        ``"videos"``, a list of paths, when videos were written); JSON-serialisable.

    Raises:
        ValueError: a bad ``num_trials`` / ``masked_modality``, or masking asked of a
            policy without ``obs_encoder``.
        KeyError: the policy reads an observation the env does not yield (the message
            lists those it has), e.g. a wrist camera's ``("observation", "wrist_rgb")``.

    Examples:
        >>> from dipole_trl import make_policy
        >>> policy = make_policy("dipole", action_dim=9, proprio_dim=9, image_size=32,
        ...                      num_points=64, down_dims=(16, 32, 64), n_obs_steps=2,
        ...                      horizon=8, n_action_steps=4, num_inference_steps=2)
        >>> result = evaluate(policy, task="close_box", num_trials=2, num_envs=2,
        ...                   masked_modality="rgb", max_steps=4, progress=False)
        >>> result["trials"], result["mean_episode_length"], result["masked"], policy.masked_modality
        (2, 4.0, 'rgb', 'none')
    """
    if num_trials < 1:
        raise ValueError(f"num_trials: got {num_trials}, expected >= 1")
    if loop not in LOOPS:
        raise ValueError(f"loop: got {loop!r}, expected one of {LOOPS}")
    if mode not in CHUNK_MODES:
        raise ValueError(f"mode: got {mode!r}, expected one of {CHUNK_MODES}")
    if loop == "collector" and mode != "plain":
        raise ValueError(
            f"mode={mode!r} runs in the lockstep loop; loop='collector' executes chunks with "
            "MultiStepActorWrapper, i.e. mode='plain'"
        )
    if masked_modality not in MaskedModality.__args__:
        raise ValueError(
            f"masked_modality: got {masked_modality!r}, expected one of {MaskedModality.__args__}"
        )
    if masked_modality != "none" and not hasattr(policy, "masked"):
        raise ValueError(
            f"masked_modality={masked_modality!r} needs a policy with a masked() context "
            f"(a DiffusionPolicy); got {type(policy).__name__}"
        )
    config = getattr(policy, "config", None)

    def attr(value, name):
        # the policy's config is the one source of its window and observation layout
        value = (
            getattr(config if config is not None else policy, name, None)
            if value is None
            else value
        )
        if value is None:
            raise ValueError(f"{name}: the policy has no attribute {name!r}; pass {name}=...")
        return int(value)

    n_obs_steps = attr(n_obs_steps, "n_obs_steps")
    n_action_steps = attr(n_action_steps, "n_action_steps")
    horizon = attr(None, "horizon") if mode != "plain" else None
    if masked_modality != "none" and hasattr(policy, "masked"):
        with policy.masked(masked_modality):  # refused here, before any env is built
            pass
    start = time.perf_counter()
    env_kwargs = dict(env_kwargs or {})
    # the history holds only the observations the policy reads (other keys, e.g.
    # "expert_action", are read as they are); a missing one is refused by make_eval_env
    # with the keys it has
    history_keys = [k for k in policy.in_keys if isinstance(k, tuple) and k[0] == OBS_KEY]
    env_kwargs.setdefault("history_keys", history_keys)
    env = make_eval_env(
        task,
        level,
        split,
        num_envs=min(num_envs, num_trials),
        # the Collector's actor reads the history from the env (CatFrames, in place); the
        # lockstep loop's executor keeps it itself, from the current frames
        n_obs_steps=n_obs_steps if loop == "collector" else None,
        image_size=attr(image_size, "image_size"),
        num_points=attr(num_points, "num_points"),
        seed=seed,
        parallel=parallel,
        variant=variant,
        max_steps=max_steps,
        **env_kwargs,
    )
    was_training = policy.training
    masking = policy.masked(masked_modality) if hasattr(policy, "masked") else nullcontext()
    try:
        policy.eval()
        device = _policy_device(policy)
        cuda = [device.index or 0] if device is not None and device.type == "cuda" else []
        with masking, torch.random.fork_rng(devices=cuda):
            torch.manual_seed(seed)
            run = dict(
                num_trials=num_trials,
                desc=f"eval {task} {level} {split} mask={masked_modality}",
                progress=progress,
                num_videos=num_videos if video_dir is not None else 0,
            )
            if loop == "lockstep":
                executor = EpisodeExecutor(
                    policy,
                    n_obs_steps=n_obs_steps,
                    n_action_steps=n_action_steps,
                    horizon=horizon,
                    batch_size=env.batch_size[0],
                    mode=mode,
                    history_keys=env_kwargs["history_keys"],
                    ensemble_decay=ensemble_decay,
                    replan_margin=replan_margin,
                )
                try:
                    counter = _run(env, executor, **run)
                finally:
                    executor.close()
            else:
                counter = _run_collector(
                    env, policy, n_action_steps=n_action_steps, policy_device=device, **run
                )
    finally:
        policy.train(was_training)
        env.close()
    result = {
        "task": task,
        "level": level,
        "split": split,
        "variant": variant,
        "masked": None if masked_modality == "none" else masked_modality,
        **counter.summary(),
    }
    if video_dir is not None and counter.videos:
        stem = f"{task.replace('/', '-')}_{level}_{split}_{masked_modality}"  # no sub-directory
        result["videos"] = _write_videos(counter.videos, video_dir, stem)
    result["seconds"] = round(time.perf_counter() - start, 3)
    logger.info("evaluate %s", result)
    return result
