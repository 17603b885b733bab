"""Evaluation on the benchmark: batched envs with history, collector rollouts, blind baseline, tables.

* :func:`make_eval_env` (``env.py``) -- ``K`` envs playing disjoint episodes of one
  seeded stream, with ``InitTracker``, ``StepCounter`` and the observation history
  ``("history", name)`` ``[K, To, ...]``; :class:`HistoryReader` maps it to a policy's
  ``in_keys``.
* :func:`evaluate` (``rollout.py``) -- success rate over exactly ``num_trials`` episodes
  through a TorchRL ``Collector`` and ``MultiStepActorWrapper``; masking; videos.
* :func:`blind_replay`, :func:`mean_action_sequence` (``blind.py``) -- the blind baseline.
* :func:`results_table`, :func:`plot_success` (``report.py``).

``docs/evaluation.md`` describes the protocol. ``dipole_trl.eval`` re-exports all of it.
"""

from dipole_trl.evaluation.blind import blind_replay, mean_action_sequence
from dipole_trl.evaluation.env import (
    EVAL_SEED,
    HISTORY_CANDIDATES,
    HISTORY_KEY,
    STEP_COUNT_KEY,
    HistoryReader,
    history_key,
    make_eval_env,
)
from dipole_trl.evaluation.report import plot_success, results_table
from dipole_trl.evaluation.rollout import MaskedModality, evaluate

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
