"""Evaluation on the benchmark: one suite of cells -> rows, lockstep rollouts, baselines, tables.

* :func:`run_suite` (``suite.py``) -- a policy and its baselines (untrained network,
  blind replay, scripted expert) over a list of :class:`Cell`; the one seed rule
  (:func:`eval_stream`); :func:`write_results` / :func:`read_results` for
  ``results.json``. Both recipes, the benchmark table and the experiment grid use it.
* :func:`make_eval_env` (``env.py``) -- ``K`` envs playing disjoint episodes of one
  seeded stream, with ``InitTracker``, ``StepCounter`` and the observation history
  ``("history", name)`` ``[K, To, ...]``; :class:`HistoryReader` maps it to a policy's
  ``in_keys``. :func:`make_policy_env` writes the history in place at the keys a policy
  reads, for TorchRL's actor wrappers (``MultiStepActorWrapper``) as they are.
* :func:`evaluate` (``rollout.py``) -- success rate over exactly ``num_trials`` episodes,
  the batch stepped in lockstep chunks (one policy call for the whole batch at each chunk
  boundary, finished sub-envs parked until it); masking; videos.
* :func:`blind_replay`, :func:`mean_action_sequence` (``blind.py``) -- the blind baseline.
* :func:`results_table`, :func:`plot_success` (``report.py``).

``docs/evaluation.md`` describes the protocol.

Examples:
    >>> from dipole_trl import make_policy
    >>> from dipole_trl.evaluation import Cell, run_suite
    >>> policy = make_policy("dipole", action_dim=9, proprio_dim=9, image_size=32,
    ...                      num_points=64, down_dims=(16, 32, 64), n_obs_steps=2,
    ...                      horizon=8, n_action_steps=4, num_inference_steps=2)
    >>> rows = run_suite(policy, [Cell("close_box", trials=2, masked="rgb")], num_envs=2,
    ...                  baselines=["expert"], progress=False, max_steps=8)
    >>> [(r["policy"], r["masked"], r["trials"]) for r in rows]
    [('trained', 'rgb', 2), ('expert', None, 2)]
"""

from dipole_trl.evaluation.blind import blind_replay, mean_action_sequence
from dipole_trl.evaluation.env import (
    EVAL_SEED,
    EVAL_STREAM_OFFSET,
    HISTORY_CANDIDATES,
    HISTORY_KEY,
    STEP_COUNT_KEY,
    HistoryReader,
    history_key,
    make_eval_env,
    make_policy_env,
)
from dipole_trl.evaluation.report import plot_success, results_table
from dipole_trl.evaluation.rollout import MaskedModality, evaluate
from dipole_trl.evaluation.suite import (
    BASELINES,
    Cell,
    ExpertActor,
    eval_stream,
    make_cells,
    read_results,
    run_suite,
    write_results,
)

__all__ = [
    "BASELINES",
    "Cell",
    "EVAL_SEED",
    "EVAL_STREAM_OFFSET",
    "ExpertActor",
    "HISTORY_CANDIDATES",
    "HISTORY_KEY",
    "STEP_COUNT_KEY",
    "HistoryReader",
    "MaskedModality",
    "blind_replay",
    "eval_stream",
    "evaluate",
    "history_key",
    "make_cells",
    "make_eval_env",
    "make_policy_env",
    "mean_action_sequence",
    "plot_success",
    "read_results",
    "results_table",
    "run_suite",
    "write_results",
]
