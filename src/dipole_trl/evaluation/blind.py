"""The blind baseline: the mean demonstration replayed open loop, without observation.

The project's rule: a task where blind replay succeeds measures nothing; report it
beside every success rate.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from dipole_trl.evaluation.batched_env import EVAL_SEED, STEP_COUNT_KEY, make_eval_env
from dipole_trl.evaluation.rollout import _run
from dipole_trl.executor import EpisodeExecutor
from dipole_trl.keys import ACTION_CHUNK_KEY, ACTION_KEY

__all__ = ["blind_replay", "mean_action_sequence"]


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
    """Writes ``actions[min(step_count, L - 1)]`` as a one-step chunk ``[K, 1, Da]``:
    open loop, no observation."""

    def __init__(self, actions: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("actions", actions)
        self.in_keys = [STEP_COUNT_KEY]
        self.out_keys = [ACTION_CHUNK_KEY]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        t = tensordict.get(STEP_COUNT_KEY).squeeze(-1).clamp(max=len(self.actions) - 1)
        return tensordict.set(ACTION_CHUNK_KEY, self.actions[t].unsqueeze(-2))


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
    :func:`evaluate` with the same ``seed``, through the same loop and counting, in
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
        :func:`evaluate`'s keys with ``masked=None`` and ``"policy": "blind"``.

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
        executor = EpisodeExecutor(
            _OpenLoop(actions), n_obs_steps=1, n_action_steps=1, batch_size=env.batch_size[0]
        )
        counter = _run(
            env,
            executor,
            num_trials=num_trials,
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
        "masked": None,
        "policy": "blind",
        **counter.summary(),
        "seconds": round(time.perf_counter() - start, 3),
    }
