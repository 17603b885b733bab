"""Deployment: a trained policy driven one raw observation at a time.

* :class:`PolicyRunner` (``runner.py``): ``PolicyRunner.from_checkpoint(path,
  device=...)``; ``act(obs) -> action`` at the control rate, with the training pipeline
  (resize, back-projection, FPS, normalization); the history and the chunk transitions
  ``"plain"``, ``"ensemble"`` (ACT's temporal ensembling), ``"async"`` (the next chunk
  denoised while the current one executes) are those of the simulation evaluation
  (:class:`dipole_trl.executor.EpisodeExecutor`); ``latency()``.
* :class:`~dipole_trl.deploy.observation.ObservationReader` (``observation.py``): the
  runner's camera side: a raw observation checked by name and turned into the policy's
  image, point cloud and proprio; :func:`~dipole_trl.deploy.observation.training_camera`,
  the camera options of a checkpoint's training data.
* :func:`policy_layout`: the policy's ``n_obs_steps``, ``horizon``, ``n_action_steps``,
  ``image_size``, ``num_points``, ``proprio_dim``, ``action_dim``.
* :func:`run_benchmark_episodes` (``benchmark.py``): benchmark episodes played through a
  runner from raw frames, counted like :func:`~dipole_trl.evaluation.evaluate` with
  episodes played to the time limit.

``docs/deploy.md`` shows the loop; ``examples/deploy_runner.py`` drives a benchmark env
through the runner beside the collector evaluation of the same checkpoint.
"""

from dipole_trl.deploy.benchmark import run_benchmark_episodes
from dipole_trl.deploy.runner import ChunkMode, PolicyRunner, policy_layout

__all__ = ["ChunkMode", "PolicyRunner", "policy_layout", "run_benchmark_episodes"]
