"""Gymnasium registration of the benchmark: ``dipole_trl/<Task>-<Level>-<Split>-v1``.

Importing :mod:`dipole_trl.envs` registers 36 ids: ``<Task>`` in ``CloseBox``,
``StackCube``, ``PickSoup``, ``PickButter``, ``PickJuice``, ``PickTomato``; ``<Level>`` in
``L0 L1 L2``; ``<Split>`` in ``IID OOD``. Keyword arguments of ``gymnasium.make`` reach
:class:`TabletopGymEnv` (``image_size``, ``num_points``, ``variant``, ...).

Observations are a dict with the TorchRL env's layout (``rgb`` uint8 [3, H, W], ``depth``
[H, W], ``intrinsics`` [3, 3], ``extrinsics`` [4, 4], ``proprio`` [9] and, with
``num_points > 0``, ``point_cloud`` [N, 3]); ``info["success"]`` is set every step and
``terminated`` is True on success, ``truncated`` at the time limit.

Examples:
    >>> import gymnasium as gym
    >>> import dipole_trl.envs
    >>> env = gym.make("dipole_trl/CloseBox-L1-OOD-v1", image_size=32, num_points=64)
    >>> obs, info = env.reset(seed=0)
    >>> obs["point_cloud"].shape, info["success"]
    ((64, 3), False)
"""

from __future__ import annotations

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

from dipole_trl.envs.base import BENCHMARK_VERSION
from dipole_trl.envs.make import TASKS, make_base_env
from dipole_trl.envs.randomization import LEVELS, SPLITS
from dipole_trl.transforms import depth_to_point_cloud

__all__ = ["TabletopGymEnv", "gym_id", "register_envs", "GYM_IDS"]


def gym_id(task: str, level: str, split: str) -> str:
    """``gym_id("pick_soup", "L1", "ood")`` -> ``"dipole_trl/PickSoup-L1-OOD-v1"``."""
    camel = "".join(part.capitalize() for part in task.split("_"))
    return f"dipole_trl/{camel}-{level}-{split.upper()}-v{BENCHMARK_VERSION}"


class TabletopGymEnv(gymnasium.Env):
    """A benchmark task behind the Gymnasium API (see the module docstring).

    Args:
        task, level, split: as in :func:`dipole_trl.envs.make_env`.

    Keyword Args:
        image_size: side of the square frames.
        num_points: points of ``point_cloud`` (0: no point cloud).
        variant: a zero-shot variant.
        render_mode: ``"rgb_array"`` or ``None``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str,
        level: str = "L0",
        split: str = "iid",
        *,
        image_size: int = 256,
        num_points: int = 4096,
        variant: str | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.env = make_base_env(task, level, split, image_size=image_size, variant=variant)
        self.num_points, self.render_mode = int(num_points), render_mode
        h = w = image_size
        inf = np.float32(np.inf)
        obs = {
            "rgb": spaces.Box(0, 255, (3, h, w), np.uint8),
            "depth": spaces.Box(0, inf, (h, w), np.float32),
            "intrinsics": spaces.Box(-inf, inf, (3, 3), np.float32),
            "extrinsics": spaces.Box(-inf, inf, (4, 4), np.float32),
            "proprio": spaces.Box(-inf, inf, (9,), np.float32),
        }
        if self.num_points > 0:
            obs["point_cloud"] = spaces.Box(-inf, inf, (self.num_points, 3), np.float32)
        self.observation_space = spaces.Dict(obs)
        low, high = self.env.action_spec.space.low.numpy(), self.env.action_spec.space.high.numpy()
        self.action_space = spaces.Box(
            low.astype(np.float32), high.astype(np.float32), (9,), np.float32
        )
        self._generator = torch.Generator()
        self._last = None

    def _obs(self) -> dict:
        rgb, depth = self.env.camera.render(self.env.data)
        obs = {
            "rgb": np.ascontiguousarray(rgb.transpose(2, 0, 1)),
            "depth": depth,
            "intrinsics": self.env.camera.intrinsics(),
            "extrinsics": self.env.camera.extrinsics(self.env.data),
            "proprio": self.env.proprio(),
        }
        if self.num_points > 0:
            points = depth_to_point_cloud(
                torch.from_numpy(depth),
                torch.from_numpy(obs["intrinsics"]),
                torch.from_numpy(obs["extrinsics"]),
                num_points=self.num_points,
                workspace=self.env.WORKSPACE,
                generator=self._generator,
                on_empty="zeros",
            )
            obs["point_cloud"] = points.numpy()
        self._last = rgb
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
            self._generator.manual_seed(seed)
        self.env.reset_state()
        return self._obs(), {"success": False, "episode_seed": self.env.episode_seed}

    def step(self, action):
        success, truncated = self.env.step_state(np.asarray(action, dtype=np.float64))
        return self._obs(), float(success), success, truncated and not success, {"success": success}

    def render(self):
        return None if self._last is None else self._last.copy()

    def close(self) -> None:
        self.env.close()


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
                        entry_point="dipole_trl.envs.gym:TabletopGymEnv",
                        kwargs={"task": task, "level": level, "split": split},
                        disable_env_checker=False,
                    )
    return GYM_IDS
