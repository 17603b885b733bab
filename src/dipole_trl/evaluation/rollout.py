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
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp
from torchrl.modules import MultiStepActorWrapper
from tqdm import tqdm

from dipole_trl.envs.observation import EPISODE_KEY
from dipole_trl.evaluation.batched_env import EVAL_SEED, STEP_COUNT_KEY, make_eval_env
from dipole_trl.executor import CHUNK_MODES, ChunkMode, EpisodeExecutor
from dipole_trl.keys import ACTION_CHUNK_KEY, ACTION_KEY, OBS_KEY, RGB_KEY
from dipole_trl.modules.condition import MaskedModality

__all__ = ["LOOPS", "MaskedModality", "evaluate"]

#: how :func:`evaluate` steps the batch: its own lockstep chunks, or a TorchRL Collector
LOOPS = ("lockstep", "collector")

logger = logging.getLogger(__name__)

_VIDEO_FPS = 20  # the tasks' control rate (CONTROL_DT = 0.05 s)


def _frame(rgb: torch.Tensor) -> np.ndarray:
    """A video frame ``[H, W, 3]`` from ``[3, H, W]`` or a stacked history ``[To, 3, H, W]``."""
    return (rgb[-1] if rgb.ndim == 4 else rgb).permute(1, 2, 0).numpy()


class _EpisodeCounter:
    """Counts episodes ``0 .. num_trials - 1`` of the stream from collector batches ``[K, T]``.

    Sub-env ``i``'s ``k``-th episode is episode ``i + k K``; it is counted at its first
    done, once. The first ``num_videos`` episodes also keep their RGB frames.
    """

    def __init__(self, num_envs: int, num_trials: int, *, num_videos: int = 0, rgb_key=RGB_KEY):
        self.num_envs, self.num_trials, self.num_videos = num_envs, num_trials, num_videos
        self.rgb_key = rgb_key
        self.played = [0] * num_envs  # episodes finished by each sub-env
        self.hit: list[int | None] = [
            None
        ] * num_envs  # step of the current episode's first success
        self.success: dict[int, bool] = {}
        self.length: dict[int, int] = {}
        self.diverged: set[int] = set()  # ended on a non-finite action or unstable physics
        self.index_seen: dict[int, int] = {}  # the env's own "episode_index", when it has one
        self.frames: dict[int, list[np.ndarray]] = {}
        self.videos: dict[int, np.ndarray] = {}  # finished episodes' [L + 1, H, W, 3]

    @property
    def finished(self) -> bool:
        return len(self.success) >= self.num_trials

    def episode_of(self, env: int) -> int:
        return env + self.played[env] * self.num_envs

    def update(self, batch: TensorDictBase, stepped: torch.Tensor | None = None) -> int:
        """Reads one batch ``[K]`` or ``[K, T]``; returns how many new episodes were counted.

        ``stepped`` (bool ``[K]``): the sub-envs really stepped; the others' rows are
        placeholders of a partial step and are skipped.
        """
        if batch.batch_dims == 1:
            batch = batch.unsqueeze(1)
        done = batch.get(("next", "done")).reshape(self.num_envs, -1).cpu().numpy()
        success = batch.get(("next", "success")).reshape(self.num_envs, -1).cpu().numpy()
        steps = batch.get(("next", STEP_COUNT_KEY)).reshape(self.num_envs, -1).cpu().numpy()
        diverged = batch.get(("next", "diverged"), default=None)
        diverged = None if diverged is None else diverged.reshape(self.num_envs, -1).cpu().numpy()
        record = self.num_videos > 0 and any(
            self.episode_of(i) < self.num_videos for i in range(self.num_envs)
        )
        rgb = batch.get(self.rgb_key, default=None) if record else None
        next_rgb = batch.get(("next", *self.rgb_key), default=None) if record else None
        index = batch.get(EPISODE_KEY, default=None)
        index = None if index is None else index.reshape(self.num_envs, -1).cpu().numpy()
        new = 0
        for i in range(self.num_envs):
            if stepped is not None and not stepped[i]:
                continue
            for t in range(done.shape[1]):
                episode = self.episode_of(i)
                if rgb is not None and episode < self.num_videos:
                    self.frames.setdefault(episode, []).append(_frame(rgb[i, t]))
                if success[i, t] and self.hit[i] is None:  # success may latch (lockstep envs)
                    self.hit[i] = int(steps[i, t])
                if not done[i, t]:
                    continue
                if rgb is not None and episode in self.frames:
                    self.frames[episode].append(_frame(next_rgb[i, t]))
                    self.videos[episode] = np.stack(self.frames.pop(episode))
                if episode < self.num_trials and episode not in self.success:
                    self.success[episode] = bool(success[i, t])
                    # steps to the first success, or to the time limit
                    self.length[episode] = self.hit[i] if success[i, t] else int(steps[i, t])
                    if diverged is not None and diverged[i, t]:
                        self.diverged.add(episode)
                    if index is not None:  # the env tells its own episode index: check it
                        self.index_seen[episode] = int(index[i, t])
                        if self.index_seen[episode] != episode:
                            raise RuntimeError(
                                f"sub-env {i} played episode {self.index_seen[episode]} where "
                                f"episode {episode} was expected: was the env reset before the "
                                "collector started, or built without episode_offset/stride?"
                            )
                    new += 1
                self.played[i] += 1
                self.hit[i] = None
        return new

    def summary(self) -> dict[str, Any]:
        episodes = sorted(self.success)[: self.num_trials]
        successes = sum(self.success[e] for e in episodes)
        return {
            "trials": len(episodes),
            "successes": int(successes),
            "success_rate": successes / max(len(episodes), 1),
            "mean_episode_length": float(np.mean([self.length[e] for e in episodes]))
            if episodes
            else 0.0,
            # failures by a non-finite action or unstable physics (never successes)
            "diverged": sum(e in self.diverged for e in episodes),
        }


def _run(
    env: EnvBase,
    executor: EpisodeExecutor,
    *,
    num_trials: int,
    desc: str,
    progress: bool,
    num_videos: int = 0,
) -> _EpisodeCounter:
    """Steps ``env`` through ``executor``, in lockstep, until ``num_trials`` episodes are counted.

    Every step the executor turns the batch's observations into one action per sub-env
    (calling the policy on the whole batch when a chunk starts). A sub-env whose episode
    ends between boundaries (:attr:`~dipole_trl.executor.EpisodeExecutor.at_boundary`)
    is parked (not stepped: TorchRL's partial ``"_step"``) and reset at the next one, so
    every episode starts at a boundary, sees the chunks it would see alone, and every
    call denoises the full batch. A sub-env whose next episode would not be counted stays
    parked.

    Why not a ``Collector``: it resets a finished sub-env at once (``reset_when_done``),
    which puts it out of phase with the batch, and ``MultiStepActorWrapper`` then queries
    the policy on the sub-batches whose chunks ran out (docs/evaluation.md, "Batching").
    """
    num_envs = env.batch_size[0]
    counter = _EpisodeCounter(num_envs, num_trials, num_videos=num_videos)

    def counted(i: int) -> bool:
        return counter.episode_of(i) < num_trials

    bar = tqdm(total=num_trials, desc=desc, unit="ep", disable=not progress, dynamic_ncols=True)
    try:
        td = env.reset()
        executor.reset()
        playing = torch.tensor([counted(i) for i in range(num_envs)])
        stepping = playing.clone()
        while playing.any() and not counter.finished:
            td.set(ACTION_KEY, executor.act(td))
            td.set("_step", stepping.clone())  # parked sub-envs are not stepped
            td = env.step(td)
            new = counter.update(td, stepping)
            if new:
                rate = sum(counter.success.values()) / len(counter.success)
                bar.set_postfix(success=f"{rate:.2f}", refresh=False)
                bar.update(new)
            stepping &= ~td.get(("next", "done")).reshape(num_envs).cpu()
            td = step_mdp(td)
            if not (executor.at_boundary or not stepping.any()):
                continue
            # a boundary: finished sub-envs with an episode left to count start it now
            restart = playing & ~stepping & torch.tensor([counted(i) for i in range(num_envs)])
            playing = stepping | restart
            if restart.any():
                td.set("_reset", restart.reshape(num_envs, 1).to(td.device))
                td = env.reset(td)
                # the sub-envs left parked start over too: the whole batch stays in phase
                executor.reset(restart | ~playing)
            stepping = playing.clone()
    finally:
        bar.close()
    return counter


def _run_collector(
    env: EnvBase,
    actor: TensorDictModuleBase,
    *,
    num_trials: int,
    n_action_steps: int,
    desc: str,
    progress: bool,
    num_videos: int = 0,
    policy_device: torch.device | None = None,
) -> _EpisodeCounter:
    """The same count through a TorchRL ``Collector`` and ``MultiStepActorWrapper`` (``env``
    stacks the history in place: the policy reads it as it is)."""
    counter = _EpisodeCounter(env.batch_size[0], num_trials, num_videos=num_videos)
    chunked = MultiStepActorWrapper(
        actor, n_steps=n_action_steps, action_keys=[ACTION_KEY], chunk_keys=[ACTION_CHUNK_KEY]
    )
    collector = Collector(
        env,
        chunked,
        frames_per_batch=env.batch_size.numel() * n_action_steps,
        total_frames=-1,
        policy_device=policy_device,
        env_device=env.device,
        storing_device="cpu",
        traj_format=None,
        auto_register_policy_transforms=False,
    )
    bar = tqdm(total=num_trials, desc=desc, unit="ep", disable=not progress, dynamic_ncols=True)
    try:
        for batch in collector:
            new = counter.update(batch)
            if new:
                rate = sum(counter.success.values()) / len(counter.success)
                bar.set_postfix(success=f"{rate:.2f}", refresh=False)
                bar.update(new)
            if counter.finished and len(counter.videos) >= min(num_videos, num_trials):
                break
    finally:
        bar.close()
        collector.shutdown(close_env=False)
    return counter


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
