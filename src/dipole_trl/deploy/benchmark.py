"""The benchmark as a robot: episodes played through a :class:`PolicyRunner` from raw frames.

:func:`run_benchmark_episodes` steps :func:`dipole_trl.envs.make_base_env` (RGB-D frame,
camera, proprio; no point cloud, no history) with the runner's actions, one call per
control step, and counts successes the way :func:`dipole_trl.evaluation.evaluate` does
(episode ``k`` of the stream ``seed``), played to the time limit with success latched
(``evaluate``'s ``env_kwargs={"end_on_success": False}``). The runner's history and chunk
execution are the evaluation's own (:class:`dipole_trl.executor.EpisodeExecutor`), so
the runner in any ``mode`` plays the episodes of ``evaluate(..., num_envs=1, mode=...)``
action for action (same inputs, same random numbers), given two details:

* the evaluation env also back-projects each episode's final frame: the runner's
  camera samples it too, so that both point samplers stay in step;
* ``warmup=True`` (default) starts with the runner's :meth:`~PolicyRunner.warmup`, as a
  robot would: it draws the noise of the probing call with which a TorchRL collector
  starts, so the episodes are those of ``evaluate(..., loop="collector")``;
  ``warmup=False`` gives those of the lockstep ``evaluate``.
"""

from __future__ import annotations

import time
from typing import Any

import torch
from torchrl.envs.utils import step_mdp

from dipole_trl.deploy.runner import PolicyRunner
from dipole_trl.envs import make_base_env

__all__ = ["run_benchmark_episodes"]


def run_benchmark_episodes(
    runner: PolicyRunner,
    *,
    task: str,
    level: str = "L0",
    split: str = "iid",
    episodes: int = 20,
    seed: int = 10_000,
    max_steps: int | None = None,
    warmup: bool = True,
) -> dict[str, Any]:
    """Plays episodes ``0 .. episodes - 1`` of the stream ``seed`` through ``runner``.

    Args:
        runner: the policy runner (its camera's seed should be ``seed``, as the
            evaluation env seeds its point sampler with it).

    Keyword Args:
        task, level, split: the benchmark cell.
        episodes: episodes played.
        seed: the episode stream and the sampling noise (``evaluate``'s ``seed``).
        max_steps: end episodes here (default: the task's ``MAX_STEPS``).
        warmup: one :meth:`~PolicyRunner.warmup` inference before the first episode
            (module docstring: which evaluation the episodes then match).

    Returns:
        ``{"trials", "successes", "success_rate", "per_episode", "mean_episode_length",
        "seconds", "latency"}`` (``latency``: :meth:`PolicyRunner.latency`).

    Examples:
        >>> from dipole_trl import make_policy
        >>> policy = make_policy("pc_dp3", action_dim=9, proprio_dim=9, image_size=32,
        ...                      num_points=64, down_dims=(16, 32, 64), num_inference_steps=2)
        >>> runner = PolicyRunner(policy, seed=0)
        >>> run_benchmark_episodes(runner, task="close_box", episodes=1, seed=0,
        ...                        max_steps=4)["mean_episode_length"]
        4.0
    """
    env = make_base_env(
        task, level, split, image_size=runner.image_size, seed=seed, end_on_success=False
    )
    successes, lengths = [], []
    start = time.perf_counter()
    try:
        with torch.random.fork_rng():
            torch.manual_seed(seed)  # evaluate() seeds the sampling noise the same way
            if warmup:  # the noise of the collector's probing call
                runner.warmup()
            for _ in range(episodes):
                td = env.reset()
                runner.reset()
                first_hit, step = None, 0
                while True:
                    td.set("action", runner.act(td))  # reads ("observation", name) entries
                    td = env.step(td)
                    step += 1
                    nxt = td["next"]
                    if bool(nxt["success"]) and first_hit is None:
                        first_hit = step
                    if bool(nxt["done"]) or (max_steps is not None and step >= max_steps):
                        if runner.uses_points:  # the eval env's sample of the final frame
                            runner.camera.points(
                                *(
                                    nxt["observation", k]
                                    for k in ("depth", "intrinsics", "extrinsics")
                                )
                            )
                        break
                    td = step_mdp(td)
                successes.append(first_hit is not None)
                lengths.append(first_hit if first_hit is not None else step)
            # an async chunk launched at the end is still being denoised: its noise comes
            # from this forked stream, not from the caller's after the fork
            runner.reset()
    finally:
        env.close()
    return {
        "trials": episodes,
        "successes": int(sum(successes)),
        "success_rate": sum(successes) / episodes,
        "per_episode": [int(s) for s in successes],
        "mean_episode_length": sum(lengths) / episodes,
        "seconds": round(time.perf_counter() - start, 2),
        "latency": runner.latency(),
    }
