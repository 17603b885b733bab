"""Gymnasium registration of the benchmark: ``dipole_trl/<Task>-<Level>-<Split>-v<N>``.

``N`` is the task's benchmark version (:func:`~dipole_trl.envs.make.benchmark_version_of`):
2 for ``CloseBox`` and ``StackCube``, 3 for the pick-and-place tasks.

Importing :mod:`dipole_trl.envs` registers 36 ids: ``<Task>`` in ``CloseBox``,
``StackCube``, ``PickSoup``, ``PickButter``, ``PickJuice``, ``PickTomato``; ``<Level>`` in
``L0 L1 L2``; ``<Split>`` in ``IID OOD``. Keyword arguments of ``gymnasium.make`` reach
:class:`SimGymEnv` (the fields of :class:`~dipole_trl.envs.options.EnvOptions`:
``image_size``, ``num_points``, ``variant``, ...).

Observations are a dict built by the TorchRL env's
:class:`~dipole_trl.envs.observation.ObservationBuilder` (``rgb`` uint8 [3, H, W], ``depth``
[H, W], ``intrinsics`` [3, 3], ``extrinsics`` [4, 4], ``proprio`` [9] and, with
``num_points > 0``, ``point_cloud`` [N, 3] and ``point_color`` [N, 3]); ``info["success"]`` is set every step and
``terminated`` is True on success, ``truncated`` at the time limit.

Examples:
    >>> import gymnasium as gym
    >>> import dipole_trl.envs
    >>> env = gym.make("dipole_trl/CloseBox-L1-OOD-v3", image_size=32, num_points=64)
    >>> obs, info = env.reset(seed=0)
    >>> obs["point_cloud"].shape, info["success"]
    ((64, 3), False)
"""

from __future__ import annotations

import gymnasium
import numpy as np

from dipole_trl.envs.core import EpisodeStream
from dipole_trl.envs.make import TASKS, benchmark_version_of, make_sim
from dipole_trl.envs.observation import ObservationBuilder
from dipole_trl.envs.options import EnvOptions
from dipole_trl.envs.randomization import LEVELS, SPLITS

__all__ = ["SimGymEnv", "TabletopGymEnv", "gym_id", "register_envs", "GYM_IDS"]


def gym_id(task: str, level: str, split: str) -> str:
    """``gym_id("pick_soup", "L1", "ood")`` -> ``"dipole_trl/PickSoup-L1-OOD-v5"``."""
    camel = "".join(part.capitalize() for part in task.split("_"))
    return f"dipole_trl/{camel}-{level}-{split.upper()}-v{benchmark_version_of(task, level)}"


class SimGymEnv(gymnasium.Env):
    """A simulator core behind the Gymnasium API (see the module docstring).

    ``reset(seed=s)`` restarts the episode stream of seed ``s`` (episode ``k`` after it
    has the layout of :func:`~dipole_trl.envs.core.episode_seed_of` ``(s, k)``, as in the
    TorchRL env) and reseeds the point sampler, so both APIs see the same observations.

    Args:
        task, level, split: as in :func:`dipole_trl.envs.make_env`.

    Keyword Args:
        render_mode: ``"rgb_array"`` or ``None``.
        **kwargs: :class:`~dipole_trl.envs.options.EnvOptions` fields (``image_size``,
            ``num_points`` (0: no point cloud), ``variant``, ``seed``, ...).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str,
        level: str = "L0",
        split: str = "iid",
        *,
        render_mode: str | None = None,
        **kwargs,
    ) -> None:
        self.options = EnvOptions.from_kwargs(**kwargs)
        self.env = self.sim = make_sim(task, level, split, self.options)
        self.builder = ObservationBuilder(self.sim, self.options)
        self.stream = EpisodeStream(
            self.options.seed, self.options.episode_offset, self.options.episode_stride
        )
        self.render_mode = render_mode
        self.observation_space = self.builder.gym_space()
        low = np.asarray(self.sim.action_low, np.float32)
        high = np.asarray(self.sim.action_high, np.float32)
        self.action_space = gymnasium.spaces.Box(low, high, low.shape, np.float32)
        self._points = self.builder.point_cloud()
        self._steps, self._last = 0, None

    def _obs(self) -> dict:
        obs = self.sim.observe()
        self._last = obs.get("rgb")
        return self.builder.gym_observation(obs, self._points)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.stream.restart(seed)
            self._points = self.builder.point_cloud(seed=seed)
        index, episode_seed = self.stream.next()
        self.sim.reset(episode_seed, episode=(self.stream.seed, index))
        self._steps = 0
        return self._obs(), {"success": False, "episode_seed": episode_seed, "episode_index": index}

    def step(self, action):
        """One control step. A non-finite action never reaches the simulator, and an
        unstable simulation is not trusted: either ends the episode as a failure
        (``truncated``, ``info["diverged"]``), as :class:`~dipole_trl.envs.torchrl_env.SimEnv` does."""
        action = np.asarray(action, dtype=np.float64)
        self._steps += 1
        if not np.isfinite(action).all():
            diverged = True
        else:
            success = bool(self.sim.step(action))
            diverged = bool(getattr(self.sim, "unstable", False))
        if diverged:
            return self._obs(), 0.0, False, True, {"success": False, "diverged": True}
        truncated = self._steps >= self.sim.max_steps
        info = {"success": success, "diverged": False}
        return self._obs(), float(success), success, truncated and not success, info

    def render(self):
        return None if self._last is None else self._last.copy()

    def close(self) -> None:
        self.sim.close()


#: The former name of :class:`SimGymEnv`.
TabletopGymEnv = SimGymEnv

GYM_IDS: list[str] = [gym_id(t, lv, s) for t in TASKS for lv in LEVELS for s in SPLITS]


def register_envs() -> list[str]:
    """Registers every id (idempotent); returns them."""
    for task in TASKS:
        for level in LEVELS:
            for split in SPLITS:
                env_id = gym_id(task, level, split)
                if env_id not in gymnasium.registry:
                    gymnasium.register(
                        id=env_id,
                        entry_point="dipole_trl.envs.gym:SimGymEnv",
                        kwargs={"task": task, "level": level, "split": split},
                        disable_env_checker=False,
                    )
    return GYM_IDS
