"""Simulated benchmarks: a simulator core per suite, TorchRL and Gymnasium adapters.

Layers, bottom-up::

    core.py          the Simulator protocol, episode_seed_of, EpisodeStream
    tabletop.py      the tabletop suite's core (scene.py, randomization.py, camera.py,
                     experts.py, receptacles.py; the tasks in tasks/)
    metaworld/       the MetaWorld suite's core (extra ``metaworld``)
    options.py       EnvOptions: every env setting but task, level and split
    observation.py   ObservationBuilder: numpy observation -> TensorDict / Gymnasium dict
    torchrl_env.py   SimEnv, the TorchRL adapter; gym.py, the Gymnasium adapter
    make.py          make_env / make_base_env / make_sim by task name

* :func:`make_env` -- a task as a TorchRL env with RGB-D, camera parameters, proprio and
  the point cloud (``DepthToPointCloud``); ``success`` in the done spec.
* :data:`TASKS` -- tabletop task name -> simulator class; MetaWorld tasks are
  ``"metaworld/<name>"``; :data:`LEVELS`, :data:`SPLITS`, :data:`VARIANTS`.
* Gymnasium ids ``dipole_trl/<Task>-<Level>-<Split>-v<N>`` (see :mod:`dipole_trl.envs.gym`).

Commands: ``python -m dipole_trl.data.generate`` (demonstrations),
``python -m dipole_trl.evaluation.benchmark_table`` (expert and blind-replay table),
``python -m dipole_trl.envs.picture`` (the image grid of docs/benchmark.md).
"""

from dipole_trl.envs.core import EpisodeStream, Simulator, episode_seed_of
from dipole_trl.envs.gym import GYM_IDS, SimGymEnv, TabletopGymEnv, gym_id, register_envs
from dipole_trl.envs.make import (
    METAWORLD_PREFIX,
    TASKS,
    make_base_env,
    make_env,
    make_sim,
    task_class,
)
from dipole_trl.envs.observation import EPISODE_KEY, EXPERT_ACTION_KEY, ObservationBuilder
from dipole_trl.envs.options import EnvOptions
from dipole_trl.envs.randomization import LEVELS, SPLITS
from dipole_trl.envs.tabletop import BENCHMARK_VERSION, VARIANTS, TabletopSim
from dipole_trl.envs.torchrl_env import SimEnv

register_envs()

__all__ = [
    "BENCHMARK_VERSION",
    "EPISODE_KEY",
    "EXPERT_ACTION_KEY",
    "GYM_IDS",
    "LEVELS",
    "METAWORLD_PREFIX",
    "SPLITS",
    "TASKS",
    "VARIANTS",
    "EnvOptions",
    "EpisodeStream",
    "ObservationBuilder",
    "SimEnv",
    "SimGymEnv",
    "Simulator",
    "TabletopGymEnv",
    "TabletopSim",
    "episode_seed_of",
    "gym_id",
    "make_base_env",
    "make_env",
    "make_sim",
    "register_envs",
    "task_class",
]
