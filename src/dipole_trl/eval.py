"""Collector-based evaluation of a policy on the benchmark, the blind baseline, and result tables.

Protocol (``docs/evaluation.md``)::

    make_eval_env(task, level, split, num_envs=K, n_obs_steps=To, ...)
        K sub-envs (SerialEnv, or ParallelEnv with parallel=True); sub-env i plays the
        episodes i, i + K, i + 2K, ... of the stream seeded with ``seed``, so no two
        sub-envs ever play the same episode; InitTracker, StepCounter, and the
        observation history ("history", name) [K, To, ...] of every observation the
        policy reads (padded at reset by repeating the first frame).
    evaluate(policy, task=..., num_trials=M, ...)
        a TorchRL Collector steps the env with MultiStepActorWrapper(policy) (each
        predicted "action_chunk" [Ta, Da] executed one action per step); episodes
        0 .. M-1 of the stream are counted, each once, at its first done; success is the
        "success" flag of that step.
    blind_replay(demonstrations, task=..., num_trials=M, ...)
        the same M episodes played open loop by the mean demonstration.
    results_table(results) / plot_success(results, path)

Key mapping. The env writes the history of ``("observation", name)`` to
``("history", name)``: TorchRL's ``CatFrames`` cannot stack frames in place on a
batched env whose sub-envs reset at different steps. :class:`HistoryReader` hands a
policy its ``in_keys`` (``("observation", name)`` ``[*B, To, ...]``) read from those
history entries; other keys (e.g. ``"expert_action"``) are read as they are.

Examples:
    >>> from dipole_trl import make_policy
    >>> from dipole_trl.eval import evaluate
    >>> policy = make_policy("dipole", action_dim=9, proprio_dim=9, image_size=32,
    ...                      num_points=64, down_dims=(16, 32, 64), n_obs_steps=2,
    ...                      horizon=8, n_action_steps=4, num_inference_steps=2)
    >>> result = evaluate(policy, task="close_box", num_trials=2, num_envs=2,
    ...                   progress=False, max_steps=8)
    >>> result["trials"], 0.0 <= result["success_rate"] <= 1.0
    (2, True)
"""

from __future__ import annotations

import functools
import logging
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.collectors import Collector
from torchrl.envs import (
    CatFrames,
    Compose,
    EnvBase,
    ExcludeTransform,
    InitTracker,
    ParallelEnv,
    SerialEnv,
    StepCounter,
    TransformedEnv,
    UnsqueezeTransform,
)
from torchrl.modules import MultiStepActorWrapper
from tqdm import tqdm

from dipole_trl.envs import make_base_env, make_env
from dipole_trl.envs.base import EPISODE_KEY
from dipole_trl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_KEY,
    OBS_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)

__all__ = [
    "EVAL_SEED",
    "HISTORY_KEY",
    "HISTORY_CANDIDATES",
    "MaskedModality",
    "HistoryReader",
    "history_key",
    "make_eval_env",
    "evaluate",
    "blind_replay",
    "mean_action_sequence",
    "results_table",
    "plot_success",
]

logger = logging.getLogger(__name__)

#: The default seed of evaluation episodes; demonstrations are generated with seed 0, and
#: episode ``k`` of seed ``s`` has layout seed ``SeedSequence([s, k])``: the streams differ.
EVAL_SEED = 10_000
#: Root of the stacked observation history written by :func:`make_eval_env`.
HISTORY_KEY = "history"
#: Observations stacked by default (those present in the env are kept).
HISTORY_CANDIDATES: tuple[NestedKey, ...] = (RGB_KEY, POINT_CLOUD_KEY, POINT_COLOR_KEY, PROPRIO_KEY)
_STAGING_KEY = "_history_frame"  # one-frame [1, ...] copies that CatFrames concatenates
_COUNTER_KEY = "step_count"
MaskedModality = Literal["none", "rgb", "point_cloud"]
_VIDEO_FPS = 20  # the tasks' control rate (CONTROL_DT = 0.05 s)


def history_key(key: NestedKey) -> NestedKey:
    """Where :func:`make_eval_env` writes the history of an observation key.

    Examples:
        >>> history_key(("observation", "rgb"))
        ('history', 'rgb')
    """
    key = (key,) if isinstance(key, str) else tuple(key)
    return (HISTORY_KEY, *(key[1:] if key[0] == OBS_KEY and len(key) > 1 else key))


# --------------------------------------------------------------------------- environment
def _make_sub_env(
    task: str,
    level: str,
    split: str,
    *,
    image_size: int,
    num_points: int,
    seed: int,
    variant: str | None,
    episode_offset: int,
    episode_stride: int,
    render: bool,
    expert: bool,
    device: str | torch.device,
) -> EnvBase:
    """One sub-env (module level, so that ``ParallelEnv`` workers can pickle it)."""
    common = dict(
        seed=seed,
        variant=variant,
        expert=expert,
        episode_offset=episode_offset,
        episode_stride=episode_stride,
        device=device,
    )
    if render:
        env = make_env(task, level, split, image_size=image_size, num_points=num_points, **common)
        base = env.base_env
    else:  # no camera at all: the blind baseline observes nothing
        env = base = make_base_env(task, level, split, render=False, image_size=image_size, **common)
    if (base.episode_offset, base.episode_stride) != (episode_offset, episode_stride):
        # Guard: a factory that drops these arguments would make every sub-env replay the
        # same episodes and silently shrink the number of distinct trials.
        base.episode_offset, base.episode_stride = int(episode_offset), int(episode_stride)
    return env


def _history_transforms(env: EnvBase, keys: Sequence[NestedKey], n_obs_steps: int) -> list:
    """UnsqueezeTransform + CatFrames per key: ``[*B, ...]`` -> ``("history", name) [*B, To, ...]``."""
    spec = env.observation_spec
    out, staged = [], []
    for key in keys:
        dim = -(spec[key].ndim - env.batch_dims + 1)  # stack before the frame's own dims
        frame = (_STAGING_KEY, *history_key(key)[1:])
        staged.append(frame)
        out.append(UnsqueezeTransform(dim, in_keys=[key], out_keys=[frame]))
        out.append(
            CatFrames(n_obs_steps, dim=dim, in_keys=[frame], out_keys=[history_key(key)], padding="same")
        )
    if staged:
        out.append(ExcludeTransform(*staged))
    return out


def make_eval_env(
    task: str,
    level: str = "L0",
    split: str = "iid",
    *,
    num_envs: int = 10,
    n_obs_steps: int = 2,
    image_size: int = 84,
    num_points: int = 512,
    seed: int = EVAL_SEED,
    parallel: bool = False,
    variant: str | None = None,
    history_keys: Sequence[NestedKey] | None = None,
    max_steps: int | None = None,
    render: bool = True,
    expert: bool = False,
    device: str | torch.device = "cpu",
) -> TransformedEnv:
    """A batch of ``num_envs`` benchmark envs playing disjoint episodes, with observation history.

    Sub-env ``i`` is ``make_env(task, level, split, seed=seed, episode_offset=i,
    episode_stride=num_envs)``: it plays episodes ``i, i + K, i + 2K, ...`` of the seeded
    stream, so the batch plays episodes ``0, 1, 2, ...`` without repeating one, whatever
    order they finish in. Transforms on the batch: :class:`~torchrl.envs.InitTracker`
    (``"is_init"``, for :class:`~torchrl.modules.MultiStepActorWrapper`),
    :class:`~torchrl.envs.StepCounter` (``"step_count"``, truncation at ``max_steps``),
    and for every history key a :class:`~torchrl.envs.CatFrames` stacking the last
    ``To`` frames at ``history_key(key)``; at reset the history repeats the first frame
    (Diffusion Policy's convention)::

        ("observation", "rgb")          uint8    [K, 3, H, W]     the current frame
        ("history", "rgb")              uint8    [K, To, 3, H, W] frames t-To+1 .. t
        ("history", "point_cloud")      float32  [K, To, N, 3]
        ("history", "proprio")          float32  [K, To, 9]
        "is_init", "step_count", "done", "success", ...          [K, 1]

    Args:
        task, level, split: as in :func:`dipole_trl.envs.make_env`.

    Keyword Args:
        num_envs: ``K`` sub-envs.
        n_obs_steps: ``To`` frames of history (the policy's ``n_obs_steps``).
        image_size, num_points: observation sizes (the policy's).
        seed: seeds the episode stream (default :data:`EVAL_SEED`).
        parallel: ``ParallelEnv`` (one process per sub-env; scripts need an
            ``if __name__ == "__main__":`` guard) instead of ``SerialEnv``.
        variant: a zero-shot variant of :data:`dipole_trl.envs.VARIANTS`.
        history_keys: observations to stack (default: those of
            :data:`HISTORY_CANDIDATES` that the env yields).
        max_steps: truncate episodes after this many steps (default: the task's own
            ``MAX_STEPS``).
        render: ``False`` builds camera-less envs (proprio only; the blind baseline).
        expert: also yield ``"expert_action"`` and ``"episode_index"``.
        device: torch device of the envs.

    Examples:
        >>> env = make_eval_env("close_box", num_envs=2, n_obs_steps=2, image_size=32,
        ...                     num_points=64)
        >>> td = env.reset()
        >>> td["history", "rgb"].shape
        torch.Size([2, 2, 3, 32, 32])
        >>> bool((td["history", "rgb"][:, 0] == td["history", "rgb"][:, 1]).all())
        True
    """
    if num_envs < 1 or n_obs_steps < 1:
        raise ValueError(
            f"num_envs / n_obs_steps: got {num_envs} / {n_obs_steps}, expected both >= 1"
        )
    factories = [
        functools.partial(
            _make_sub_env,
            task,
            level,
            split,
            image_size=image_size,
            num_points=num_points,
            seed=seed,
            variant=variant,
            episode_offset=i,
            episode_stride=num_envs,
            render=render,
            expert=expert,
            device=device,
        )
        for i in range(num_envs)
    ]
    batched = (ParallelEnv if parallel else SerialEnv)(num_envs, factories)
    spec = batched.observation_spec
    if history_keys is None:
        history_keys = [k for k in HISTORY_CANDIDATES if k in spec.keys(True, True)]
    else:
        missing = [k for k in history_keys if k not in spec.keys(True, True)]
        if missing:
            present = sorted(str(k) for k in spec.keys(True, True))
            raise KeyError(f"history_keys {missing} are not observations of the env; it has {present}")
    transforms = [InitTracker(), StepCounter(max_steps)]
    transforms += _history_transforms(batched, list(history_keys), n_obs_steps)
    return TransformedEnv(batched, Compose(*transforms))


class HistoryReader(TensorDictModuleBase):
    """Calls a policy on the history entries of :func:`make_eval_env`: the key mapping.

    Each ``in_key`` of ``policy`` is read from ``history_key(in_key)`` when the input
    holds it (``("observation", "rgb")`` <- ``("history", "rgb")``, ``[*B, To, ...]``),
    otherwise from ``in_key`` itself; the policy's ``out_keys`` are written back into
    the input.

    Args:
        policy: a TensorDict module with ``in_keys`` and ``out_keys``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> last = TensorDictModule(lambda x: x[:, -1:], in_keys=[("observation", "proprio")],
        ...                         out_keys=["action_chunk"])
        >>> td = TensorDict({("history", "proprio"): torch.arange(6.).view(1, 2, 3)}, [1])
        >>> HistoryReader(last)(td)["action_chunk"]
        tensor([[[3., 4., 5.]]])
    """

    def __init__(self, policy: TensorDictModuleBase) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys = [history_key(k) for k in policy.in_keys] + list(policy.in_keys)
        self.out_keys = list(policy.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        inputs = {}
        for key in self.policy.in_keys:
            value = tensordict.get(history_key(key), default=None)
            if value is None:
                value = tensordict.get(key, default=None)
            if value is None:
                present = sorted(str(k) for k in tensordict.keys(True, True))
                raise KeyError(
                    f"the policy reads {key!r}: neither {history_key(key)!r} nor {key!r} is in "
                    f"the env output, which holds {present}"
                )
            inputs[key] = value
        out = self.policy(TensorDict(inputs, batch_size=tensordict.batch_size, device=tensordict.device))
        for key in self.policy.out_keys:
            tensordict.set(key, out.get(key))
        return tensordict


# --------------------------------------------------------------------------- rollouts
class _EpisodeCounter:
    """Counts episodes ``0 .. num_trials - 1`` of the stream from collector batches ``[K, T]``.

    Sub-env ``i``'s ``k``-th episode is episode ``i + k K``; it is counted at its first
    done, once. The first ``num_videos`` episodes also keep their RGB frames.
    """

    def __init__(self, num_envs: int, num_trials: int, *, num_videos: int = 0, rgb_key=RGB_KEY):
        self.num_envs, self.num_trials, self.num_videos = num_envs, num_trials, num_videos
        self.rgb_key = rgb_key
        self.played = [0] * num_envs  # episodes finished by each sub-env
        self.success: dict[int, bool] = {}
        self.length: dict[int, int] = {}
        self.index_seen: dict[int, int] = {}  # the env's own "episode_index", when it has one
        self.frames: dict[int, list[np.ndarray]] = {}
        self.videos: dict[int, np.ndarray] = {}  # finished episodes' [L + 1, H, W, 3]

    @property
    def finished(self) -> bool:
        return len(self.success) >= self.num_trials

    def episode_of(self, env: int) -> int:
        return env + self.played[env] * self.num_envs

    def update(self, batch: TensorDictBase) -> int:
        """Reads one batch; returns how many new episodes were counted."""
        done = batch.get(("next", "done")).reshape(self.num_envs, -1)
        success = batch.get(("next", "success")).reshape(self.num_envs, -1)
        steps = batch.get(("next", _COUNTER_KEY)).reshape(self.num_envs, -1)
        record = self.num_videos > 0 and any(self.episode_of(i) < self.num_videos for i in range(self.num_envs))
        rgb = batch.get(self.rgb_key, default=None) if record else None
        next_rgb = batch.get(("next", *self.rgb_key), default=None) if record else None
        index = batch.get(EPISODE_KEY, default=None)
        index = None if index is None else index.reshape(self.num_envs, -1)
        new = 0
        for i in range(self.num_envs):
            for t in range(done.shape[1]):
                episode = self.episode_of(i)
                if rgb is not None and episode < self.num_videos:
                    self.frames.setdefault(episode, []).append(rgb[i, t].permute(1, 2, 0).numpy())
                if not done[i, t]:
                    continue
                if rgb is not None and episode in self.frames:
                    self.frames[episode].append(next_rgb[i, t].permute(1, 2, 0).numpy())
                    self.videos[episode] = np.stack(self.frames.pop(episode))
                if episode < self.num_trials and episode not in self.success:
                    self.success[episode] = bool(success[i, t])
                    self.length[episode] = int(steps[i, t])
                    if index is not None:
                        self.index_seen[episode] = int(index[i, t])
                    new += 1
                self.played[i] += 1
        return new

    def summary(self) -> dict[str, Any]:
        episodes = sorted(self.success)[: self.num_trials]
        successes = sum(self.success[e] for e in episodes)
        return {
            "trials": len(episodes),
            "successes": int(successes),
            "success_rate": successes / max(len(episodes), 1),
            "mean_episode_length": float(np.mean([self.length[e] for e in episodes])) if episodes else 0.0,
        }


def _run(
    env: EnvBase,
    actor: TensorDictModuleBase,
    *,
    num_trials: int,
    steps_per_batch: int,
    desc: str,
    progress: bool,
    num_videos: int = 0,
    policy_device: torch.device | None = None,
) -> _EpisodeCounter:
    """Steps ``env`` with ``actor`` through a Collector until ``num_trials`` episodes are counted."""
    counter = _EpisodeCounter(env.batch_size[0], num_trials, num_videos=num_videos)
    collector = Collector(
        env,
        actor,
        frames_per_batch=env.batch_size.numel() * steps_per_batch,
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
            bar.update(counter.update(batch))
            if counter.success:
                bar.set_postfix(success=f"{sum(counter.success.values()) / len(counter.success):.2f}")
            if counter.finished and len(counter.videos) >= min(num_videos, num_trials):
                break
    finally:
        bar.close()
        collector.shutdown(close_env=False)
    return counter


def _write_videos(videos: Mapping[int, np.ndarray], video_dir: str | os.PathLike, stem: str) -> list[str]:
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (the mp4 writer's backend)
    except ImportError as err:  # pragma: no cover
        raise ImportError("writing mp4 videos needs imageio and imageio-ffmpeg: pip install imageio-ffmpeg") from err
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
) -> dict[str, Any]:
    """Success rate of ``policy`` over episodes ``0 .. num_trials - 1`` of a seeded stream.

    The policy runs closed loop through a TorchRL :class:`~torchrl.collectors.Collector`
    on :func:`make_eval_env`'s batch; :class:`~torchrl.modules.MultiStepActorWrapper`
    executes the ``n_action_steps`` actions of each ``"action_chunk"`` ``[*B, Ta, Da]``
    one per step and calls the policy again when they run out or a sub-env resets.
    Each episode counts once, at its first done; success is its ``"success"`` flag there.
    During the run the policy is in eval mode, ``policy.obs_encoder.masked_modality``
    is ``masked_modality``, and torch's RNG is forked and seeded with ``seed``; all
    three are restored afterwards.

    Args:
        policy: a :class:`~dipole_trl.policy.DiffusionPolicy`, or any TensorDict module
            writing ``"action_chunk"`` ``[*B, Ta, Da]`` from the keys it reads
            (observation keys come from the history, see :class:`HistoryReader`).

    Keyword Args:
        task, level, split: the benchmark cell.
        num_trials: episodes counted.
        num_envs: sub-envs stepped as one batch (``min(num_envs, num_trials)`` are built).
        seed: the episode stream (default :data:`EVAL_SEED`, disjoint from the
            demonstrations' stream 0) and the sampling noise.
        masked_modality: ``"rgb"`` or ``"point_cloud"`` zeroes that modality's feature
            (the paper's masking evaluation); needs ``policy.obs_encoder``.
        parallel: sub-envs in worker processes (``ParallelEnv``).
        video_dir, num_videos: write the RGB frames of episodes ``0 .. num_videos - 1``
            to ``video_dir/<task>_<level>_<split>_<masking>_ep<k>.mp4``.
        progress: a tqdm bar with ETA.
        max_steps: truncate episodes here (default: the task's ``MAX_STEPS``).
        variant: a zero-shot variant.
        n_obs_steps, n_action_steps, image_size, num_points: default to the policy's
            attributes of those names (needed for a policy without them).
        env_kwargs: more keyword arguments of :func:`make_eval_env` (e.g.
            ``{"expert": True}`` for a policy reading ``"expert_action"``). A fresh env
            is built for every call, so that every call plays the same episodes.

    Returns:
        ``{"task", "level", "split", "variant", "masked_modality", "trials",
        "successes", "success_rate", "mean_episode_length", "seconds"}`` (plus
        ``"videos"``, a list of paths, when videos were written); JSON-serialisable.

    Raises:
        ValueError: a bad ``num_trials`` / ``masked_modality``, or masking asked of a
            policy without ``obs_encoder``.
    """
    if num_trials < 1:
        raise ValueError(f"num_trials: got {num_trials}, expected >= 1")
    if masked_modality not in MaskedModality.__args__:
        raise ValueError(f"masked_modality: got {masked_modality!r}, expected one of {MaskedModality.__args__}")
    encoder = getattr(policy, "obs_encoder", None)
    if masked_modality != "none" and encoder is None:
        raise ValueError(
            f"masked_modality={masked_modality!r} needs a policy with an obs_encoder; "
            f"got {type(policy).__name__}"
        )

    def attr(value, name):
        value = getattr(policy, name, None) if value is None else value
        if value is None:
            raise ValueError(f"{name}: the policy has no attribute {name!r}; pass {name}=...")
        return int(value)

    n_obs_steps = attr(n_obs_steps, "n_obs_steps")
    n_action_steps = attr(n_action_steps, "n_action_steps")
    start = time.perf_counter()
    env = make_eval_env(
        task,
        level,
        split,
        num_envs=min(num_envs, num_trials),
        n_obs_steps=n_obs_steps,
        image_size=attr(image_size, "image_size"),
        num_points=attr(num_points, "num_points"),
        seed=seed,
        parallel=parallel,
        variant=variant,
        max_steps=max_steps,
        **(env_kwargs or {}),
    )
    actor = MultiStepActorWrapper(
        HistoryReader(policy),
        n_steps=n_action_steps,
        action_keys=[ACTION_KEY],
        chunk_keys=[ACTION_CHUNK_KEY],
    )
    was_training = policy.training
    previous_mask = encoder.masked_modality if encoder is not None else None
    try:
        policy.eval()
        if encoder is not None:
            encoder.masked_modality = masked_modality
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            counter = _run(
                env,
                actor,
                num_trials=num_trials,
                steps_per_batch=max(n_action_steps, 8),
                desc=f"eval {task} {level} {split} mask={masked_modality}",
                progress=progress,
                num_videos=num_videos if video_dir is not None else 0,
                policy_device=_policy_device(policy),
            )
    finally:
        policy.train(was_training)
        if encoder is not None:
            encoder.masked_modality = previous_mask
        env.close()
    result = {
        "task": task,
        "level": level,
        "split": split,
        "variant": variant,
        "masked_modality": masked_modality,
        **counter.summary(),
    }
    if video_dir is not None and counter.videos:
        stem = f"{task}_{level}_{split}_{masked_modality}"
        result["videos"] = _write_videos(counter.videos, video_dir, stem)
    result["seconds"] = round(time.perf_counter() - start, 3)
    logger.info("evaluate %s", result)
    return result


# --------------------------------------------------------------------------- blind baseline
def mean_action_sequence(
    sequences: Sequence[torch.Tensor], *, quaternion: slice | None = slice(3, 7)
) -> torch.Tensor:
    """The per-step mean of action sequences aligned on time, ``[max L, Da]``.

    Shorter sequences are padded with their last action. The mean of unit quaternions
    (``quaternion`` channels, the benchmark's ``[x, y, z, qw, qx, qy, qz, left, right]``
    layout) is renormalised; ``quaternion=None`` leaves every channel a plain mean.

    Args:
        sequences: ``[L_i, Da]`` each.

    Examples:
        >>> a = torch.zeros(2, 2); b = torch.ones(3, 2)
        >>> mean_action_sequence([a, b], quaternion=None)
        tensor([[0.5000, 0.5000],
                [0.5000, 0.5000],
                [0.5000, 0.5000]])
    """
    if not sequences:
        raise ValueError("mean_action_sequence: got no sequence, expected at least one [L, Da]")
    dims = {tuple(s.shape[1:]) for s in sequences}
    if len(dims) != 1 or any(s.ndim != 2 or len(s) == 0 for s in sequences):
        raise ValueError(
            f"mean_action_sequence: got shapes {[list(s.shape) for s in sequences]}, expected "
            "non-empty [L_i, Da] with one Da"
        )
    length = max(len(s) for s in sequences)
    padded = torch.stack(
        [torch.cat([s, s[-1:].expand(length - len(s), -1)]) for s in (s.float() for s in sequences)]
    )
    mean = padded.mean(0)
    if quaternion is not None and mean.shape[-1] >= quaternion.stop:
        q = mean[:, quaternion]
        mean[:, quaternion] = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return mean


class _OpenLoop(TensorDictModuleBase):
    """Writes ``actions[min(step_count, L - 1)]`` as the action: open loop, no observation."""

    def __init__(self, actions: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("actions", actions)
        self.in_keys = [_COUNTER_KEY]
        self.out_keys = [ACTION_KEY]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        t = tensordict.get(_COUNTER_KEY).squeeze(-1).clamp(max=len(self.actions) - 1)
        return tensordict.set(ACTION_KEY, self.actions[t])


def blind_replay(
    buffer_or_actions: Any,
    *,
    task: str,
    level: str = "L0",
    split: str = "iid",
    num_trials: int = 100,
    num_envs: int = 10,
    seed: int = EVAL_SEED,
    parallel: bool = False,
    progress: bool = True,
    max_steps: int | None = None,
    variant: str | None = None,
    episodes: Sequence[int] | None = None,
) -> dict[str, Any]:
    """The blind baseline: the mean demonstration replayed open loop on the evaluation episodes.

    No observation reaches it: at step ``t`` of every episode it plays action ``t`` of
    :func:`mean_action_sequence` of the demonstrations (its last action after the
    end). It runs on the same episodes ``0 .. num_trials - 1`` of the same stream as
    :func:`evaluate` with the same ``seed``, through the same collector and counting, in
    camera-less envs. A task where it succeeds does not measure perception: report it
    beside every success rate.

    Args:
        buffer_or_actions: a :class:`~dipole_trl.data.DemonstrationBuffer` (its
            ``episodes`` are averaged, or ``episodes``), a list of ``[L_i, Da]`` action
            sequences to average, or one ``[L, Da]`` tensor replayed as it is.

    Keyword Args:
        task, level, split, num_trials, num_envs, seed, parallel, progress, max_steps,
        variant: as in :func:`evaluate`.
        episodes: the buffer's episode ids to average (default ``buffer.episodes``).

    Returns:
        :func:`evaluate`'s keys with ``masked_modality="none"`` and ``"policy": "blind"``.

    Examples:
        >>> import torch
        >>> still = torch.tensor([[0.0, -0.12, 1.1, 1, 0, 0, 0, 0.04, 0.04]]).expand(5, 9)
        >>> r = blind_replay(still, task="close_box", num_trials=2, num_envs=2, progress=False)
        >>> r["policy"], r["successes"]
        ('blind', 0)
    """
    if num_trials < 1:
        raise ValueError(f"num_trials: got {num_trials}, expected >= 1")
    if isinstance(buffer_or_actions, torch.Tensor):
        if buffer_or_actions.ndim != 2:
            raise ValueError(
                f"blind_replay: got an action tensor of shape {list(buffer_or_actions.shape)}, "
                "expected [L, Da]"
            )
        actions = buffer_or_actions.float()
    elif hasattr(buffer_or_actions, "episode"):
        ids = list(buffer_or_actions.episodes if episodes is None else episodes)
        actions = mean_action_sequence([buffer_or_actions.episode(i).get(ACTION_KEY) for i in ids])
    else:
        actions = mean_action_sequence([torch.as_tensor(a) for a in buffer_or_actions])
    start = time.perf_counter()
    env = make_eval_env(
        task,
        level,
        split,
        num_envs=min(num_envs, num_trials),
        seed=seed,
        parallel=parallel,
        variant=variant,
        max_steps=max_steps,
        render=False,
        history_keys=(),
    )
    try:
        counter = _run(
            env,
            _OpenLoop(actions),
            num_trials=num_trials,
            steps_per_batch=16,
            desc=f"blind {task} {level} {split}",
            progress=progress,
        )
    finally:
        env.close()
    return {
        "task": task,
        "level": level,
        "split": split,
        "variant": variant,
        "masked_modality": "none",
        "policy": "blind",
        **counter.summary(),
        "seconds": round(time.perf_counter() - start, 3),
    }


# --------------------------------------------------------------------------- tables and plots
def _cell(result: Mapping[str, Any]) -> tuple:
    return (result["task"], result["level"], result.get("variant"), result["split"])


def _blind_of(results: Sequence[Mapping[str, Any]]) -> dict[tuple, Mapping[str, Any]]:
    return {_cell(r): r for r in results if r.get("policy") == "blind"}


def _rate(result: Mapping[str, Any] | None) -> str:
    if result is None:
        return "-"
    return f"{result['success_rate']:.2f} ({result['successes']}/{result['trials']})"


def results_table(results: Sequence[Mapping[str, Any]]) -> str:
    """A markdown table: one row per task, level, split and masking, the blind baseline beside.

    Args:
        results: dicts from :func:`evaluate` and :func:`blind_replay` (a blind result is
            shown beside every policy result of its task, level, variant and split).

    Returns:
        The table, rows in the order given (blind results alone, without a policy
        result of their cell, get a row of their own).

    Examples:
        >>> rows = [dict(task="close_box", level="L0", split="iid", masked_modality="none",
        ...              trials=10, successes=9, success_rate=0.9),
        ...         dict(task="close_box", level="L0", split="iid", masked_modality="none",
        ...              trials=10, successes=1, success_rate=0.1, policy="blind")]
        >>> print(results_table(rows))
        | task | level | split | masking | success | successes / trials | blind replay |
        |---|---|---|---|---|---|---|
        | close_box | L0 | iid | none | 0.90 | 9 / 10 | 0.10 (1/10) |
    """
    blind = _blind_of(results)
    lines = [
        "| task | level | split | masking | success | successes / trials | blind replay |",
        "|---|---|---|---|---|---|---|",
    ]
    shown = set()
    for r in results:
        if r.get("policy") == "blind":
            continue
        split = r["split"] if r.get("variant") is None else f"{r['split']} ({r['variant']})"
        b = blind.get(_cell(r))
        shown.add(_cell(r))
        lines.append(
            f"| {r['task']} | {r['level']} | {split} | {r['masked_modality']} | "
            f"{r['success_rate']:.2f} | {r['successes']} / {r['trials']} | {_rate(b)} |"
        )
    for cell, b in blind.items():
        if cell not in shown:
            split = b["split"] if b.get("variant") is None else f"{b['split']} ({b['variant']})"
            lines.append(f"| {b['task']} | {b['level']} | {split} | - | - | - | {_rate(b)} |")
    return "\n".join(lines)


def plot_success(results: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> str:
    """A PNG bar chart: success rate per split (groups) and masking (bars), blind replay marked.

    Each group is one task / level / split; its bars are the maskings in the order
    they first appear, each labelled ``successes/trials``; a black dashed segment
    across the group marks the blind baseline of that cell. Uses matplotlib's Agg
    backend (no display).

    Args:
        results: dicts from :func:`evaluate` and :func:`blind_replay`.
        path: the PNG to write (parent folders are created).

    Returns:
        ``str(path)``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    blind = _blind_of(results)
    policy_rows = [r for r in results if r.get("policy") != "blind"]
    cells = list(dict.fromkeys(_cell(r) for r in policy_rows)) or list(blind)
    maskings = list(dict.fromkeys(r["masked_modality"] for r in policy_rows))
    width = 0.8 / max(len(maskings), 1)
    fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(cells) + 1), 3.6), dpi=120)
    for j, masking in enumerate(maskings):
        for g, cell in enumerate(cells):
            match = [r for r in policy_rows if _cell(r) == cell and r["masked_modality"] == masking]
            if not match:
                continue
            r = match[-1]
            x = g - 0.4 + width * (j + 0.5)
            ax.bar(x, r["success_rate"], width, color=f"C{j}", label=masking if g == 0 else None)
            ax.text(x, r["success_rate"] + 0.02, f"{r['successes']}/{r['trials']}", ha="center", fontsize=7)
    for g, cell in enumerate(cells):
        if cell in blind:
            label = "blind replay" if g == next(i for i, c in enumerate(cells) if c in blind) else None
            ax.hlines(blind[cell]["success_rate"], g - 0.45, g + 0.45, colors="k", linestyles="--", label=label)
    ax.set_xticks(range(len(cells)))
    ax.set_xticklabels(
        [f"{t} {lv}\n{s}" + (f" ({v})" if v else "") for t, lv, v, s in cells], fontsize=8
    )
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("success rate")
    ax.legend(title="masked", fontsize=7, title_fontsize=7, loc="upper right")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return str(path)
