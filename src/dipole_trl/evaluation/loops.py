"""The loops that step an evaluation batch until ``num_trials`` episodes are counted.

:func:`_run` steps the batch in lockstep chunks through an
:class:`~dipole_trl.executor.EpisodeExecutor`, parking a finished sub-env until the next
chunk boundary; :func:`_run_collector` runs the same episodes through TorchRL's
``Collector`` and ``MultiStepActorWrapper``. Both count with one :class:`_EpisodeCounter`
(episode ``k`` of the stream is sub-env ``k mod K``'s ``k // K``-th, counted once, at its
first done) and keep the frames of the first episodes for videos. :func:`evaluate`
(``rollout.py``) builds the env and the executor, picks the loop, and reports.
"""

from __future__ import annotations

from typing import Any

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
from dipole_trl.evaluation.batched_env import STEP_COUNT_KEY
from dipole_trl.executor import EpisodeExecutor
from dipole_trl.keys import ACTION_CHUNK_KEY, ACTION_KEY, RGB_KEY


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
