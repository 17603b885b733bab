"""Evaluation on the benchmark: one suite of cases -> rows, lockstep rollouts, baselines, tables.

* :func:`run_suite` (``suite.py``) -- a policy and its baselines (untrained network,
  blind replay, scripted expert) over a list of :class:`EvalCase`; the one seed rule
  (:func:`eval_stream`); :func:`write_results` / :func:`read_results` for
  ``results.json`` (:mod:`dipole_trl.results_schema`'s, re-exported). Both recipes, the
  benchmark table and the experiment grid use it.
* :func:`make_eval_env` (``batched_env.py``) -- ``K`` envs playing disjoint episodes of one
  seeded stream, with ``InitTracker``, ``StepCounter`` and the observations at their
  stock keys (given ``n_obs_steps``, stacked in place by ``CatFrames``:
  ``[K, To, ...]``). :func:`make_policy_env` stacks them at the keys a policy reads, for
  TorchRL's actor wrappers (``MultiStepActorWrapper``) as they are.
* :func:`evaluate` (``rollout.py``) -- success rate over exactly ``num_trials`` episodes,
  the batch stepped in lockstep chunks through :class:`dipole_trl.executor.EpisodeExecutor`
  (the robot runner's history and chunk execution; one policy call for the whole batch at
  each chunk boundary, finished sub-envs parked until it); masking; videos.
* :func:`blind_replay`, :func:`mean_action_sequence` (``blind.py``) -- the blind baseline.
* :class:`RowStore` (``row_store.py``) -- the rows finished so far, on disk: a stopped
  evaluation resumes at the first row it lacks.
* :func:`results_table`, :func:`plot_success` (``report.py``).

``docs/evaluation.md`` describes the protocol.

Examples:
    >>> from dipole_trl import make_policy
    >>> from dipole_trl.evaluation import EvalCase, run_suite
    >>> policy = make_policy("dipole", action_dim=9, proprio_dim=9, image_size=32,
    ...                      num_points=64, down_dims=(16, 32, 64), n_obs_steps=2,
    ...                      horizon=8, n_action_steps=4, num_inference_steps=2)
    >>> rows = run_suite(policy, [EvalCase("close_box", trials=2, masked="rgb")], num_envs=2,
    ...                  baselines=["expert"], progress=False, max_steps=8)
    >>> [(r["policy"], r["masked"], r["trials"]) for r in rows]
    [('trained', 'rgb', 2), ('expert', None, 2)]
"""

from dipole_trl.evaluation.blind import blind_replay, mean_action_sequence
from dipole_trl.evaluation.batched_env import (
    EVAL_SEED,
    EVAL_STREAM_OFFSET,
    HISTORY_CANDIDATES,
    STEP_COUNT_KEY,
    make_eval_env,
    make_policy_env,
)
from dipole_trl.evaluation.report import plot_success, results_table
from dipole_trl.evaluation.rollout import MaskedModality, evaluate
from dipole_trl.evaluation.row_store import RowStore, fingerprint
from dipole_trl.evaluation.suite import (
    BASELINES,
    EvalCase,
    ExpertActor,
    eval_stream,
    make_cases,
    run_suite,
)
from dipole_trl.results_schema import read_results, write_results

__all__ = [
    "BASELINES",
    "EvalCase",
    "EVAL_SEED",
    "EVAL_STREAM_OFFSET",
    "ExpertActor",
    "RowStore",
    "fingerprint",
    "HISTORY_CANDIDATES",
    "STEP_COUNT_KEY",
    "MaskedModality",
    "blind_replay",
    "eval_stream",
    "evaluate",
    "make_cases",
    "make_eval_env",
    "make_policy_env",
    "mean_action_sequence",
    "plot_success",
    "read_results",
    "results_table",
    "run_suite",
    "write_results",
]
