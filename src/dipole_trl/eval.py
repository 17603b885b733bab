"""Collector-based evaluation of a policy on the benchmark, the blind baseline, and result tables.

The public names of :mod:`dipole_trl.evaluation` (one concept per file there), in one place.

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

from dipole_trl.evaluation import (
    EVAL_SEED,
    HISTORY_CANDIDATES,
    HISTORY_KEY,
    STEP_COUNT_KEY,
    HistoryReader,
    MaskedModality,
    blind_replay,
    evaluate,
    history_key,
    make_eval_env,
    mean_action_sequence,
    plot_success,
    results_table,
)

__all__ = [
    "EVAL_SEED",
    "HISTORY_CANDIDATES",
    "HISTORY_KEY",
    "STEP_COUNT_KEY",
    "HistoryReader",
    "MaskedModality",
    "blind_replay",
    "evaluate",
    "history_key",
    "make_eval_env",
    "mean_action_sequence",
    "plot_success",
    "results_table",
]
