"""``SimEnv``: the TorchRL ``EnvBase`` adapter over any simulator core.

The adapter owns what is TorchRL's business and nothing else: the seeded episode stream
(:class:`~dipole_trl.envs.core.EpisodeStream`), the time limit, the done flags
(``success`` in the done spec, latched when episodes play to the time limit), the specs
and the tensordicts (through :class:`~dipole_trl.envs.observation.ObservationBuilder`).
The point cloud is a transform on top (``make_env`` appends ``DepthToPointCloud``).

Attributes of the core (``model``, ``data``, ``camera``, task helpers such as
``body_pose_table``) are read and written through the adapter, as through a Gymnasium
wrapper; ``env.sim`` is the core itself.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from dipole_trl.envs.core import EpisodeStream, Simulator
from dipole_trl.envs.observation import ObservationBuilder
from dipole_trl.envs.options import EnvOptions

__all__ = ["SimEnv"]


class SimEnv(EnvBase):
    """A simulator core as an unbatched TorchRL env.

    Per step (see :mod:`dipole_trl.envs.observation`): the camera entries, ``proprio``,
    with ``expert=True`` ``"expert_action"`` and ``"episode_index"``; ``"reward"`` float32
    [1] (1 while solved) and ``"done"`` / ``"terminated"`` / ``"truncated"`` /
    ``"success"`` bool [1], and ``"diverged"`` bool [1]: the episode ended as a failure on
    a non-finite action or an unstable simulation (the action never reaches the core).

    Args:
        sim: a :class:`~dipole_trl.envs.core.Simulator`, built with the options'
            ``render``, ``expert``, ``image_size`` and ``variant``.
        options: :class:`~dipole_trl.envs.options.EnvOptions`; this adapter reads
            ``seed``, ``episode_offset``, ``episode_stride``, ``end_on_success``,
            ``render``, ``expert``, ``image_size`` and ``device``.

    Examples:
        >>> from dipole_trl.envs import make_base_env
        >>> env = make_base_env("close_box", image_size=32, seed=0, expert=True)
        >>> td = env.reset()
        >>> td["observation", "rgb"].shape, td["episode_index"].item()
        (torch.Size([3, 32, 32]), 0)
        >>> env.close()
    """

    def __init__(self, sim: Simulator, options: EnvOptions | None = None) -> None:
        options = options or EnvOptions()
        super().__init__(device=options.device, batch_size=torch.Size([]))
        self.options = options
        self.builder = ObservationBuilder(sim, options)
        self.stream = EpisodeStream(options.seed, options.episode_offset, options.episode_stride)
        self.end_on_success = bool(options.end_on_success)
        self.episode_index, self.episode_seed = -1, None
        self._steps, self._succeeded, self._diverged = 0, False, False
        # Last: from here on, a name the adapter does not have reaches the core.
        self.sim = sim
        self._make_specs()

    # ------------------------------------------------------------------ core access
    def __getattr__(self, name: str):
        try:
            return super().__getattr__(name)
        except AttributeError:
            sim = self.__dict__.get("sim")
            if sim is None or name.startswith("__"):
                raise
            return getattr(sim, name)

    def __setattr__(self, name: str, value) -> None:
        sim = self.__dict__.get("sim")
        if (
            sim is not None
            and name not in self.__dict__
            and not hasattr(type(self), name)
            and hasattr(sim, name)
        ):
            setattr(sim, name, value)  # a core setting, e.g. MAX_TRANSLATION
        else:
            super().__setattr__(name, value)

    @property
    def MAX_STEPS(self) -> int:  # noqa: N802 - the tasks' class constant, kept for callers
        return self.sim.max_steps

    @property
    def WORKSPACE(self):  # noqa: N802
        return self.sim.workspace

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        dev = self.device
        self.observation_spec = self.builder.observation_spec()
        low = torch.as_tensor(np.asarray(self.sim.action_low, np.float32))
        high = torch.as_tensor(np.asarray(self.sim.action_high, np.float32))
        self.action_spec = Bounded(low, high, shape=low.shape, dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=dev)
        flag = lambda: Categorical(2, shape=(1,), dtype=torch.bool, device=dev)  # noqa: E731
        self.done_spec = Composite(
            done=flag(),
            terminated=flag(),
            truncated=flag(),
            success=flag(),
            diverged=flag(),
            device=dev,
        )

    # ------------------------------------------------------------------ episodes
    def reset_state(self, episode_seed: int | None = None) -> None:
        """Starts the next episode of the stream (or the one of ``episode_seed``, index -1)
        in the physics, without an observation."""
        episode = None
        if episode_seed is None:
            self.episode_index, episode_seed = self.stream.next()
            episode = (self.stream.seed, self.episode_index)
        else:
            self.episode_index = -1
        self.episode_seed = int(episode_seed)
        self.sim.reset(self.episode_seed, episode=episode)
        self._steps, self._succeeded, self._diverged = 0, False, False

    def step_state(self, action) -> tuple[bool, bool]:
        """Applies one action for a control step; returns ``(success, truncated)``.

        A non-finite action never reaches the simulator, and an unstable simulation is not
        trusted: either ends the episode here as a failure with ``diverged`` set.
        """
        action = np.asarray(action, dtype=np.float64)
        self._steps += 1
        if not np.isfinite(action).all():
            self._diverged = True
        else:
            success = bool(self.sim.step(action))
            self._diverged = bool(getattr(self.sim, "unstable", False))
        if self._diverged:
            self._succeeded = False
            return False, True
        return success, self._steps >= self.sim.max_steps

    def _flags(self, success: bool, truncated: bool) -> dict:
        t = lambda v: torch.tensor([v], dtype=torch.bool)  # noqa: E731
        if not self.end_on_success:  # success latches; only the time limit ends the episode
            self._succeeded |= success
            return {
                "done": t(truncated),
                "terminated": t(False),
                "truncated": t(truncated),
                "success": t(self._succeeded),
                "diverged": t(self._diverged),
            }
        return {
            "done": t(success or truncated),
            "terminated": t(success),
            "truncated": t(truncated and not success),
            "success": t(success),
            "diverged": t(self._diverged),
        }

    # ------------------------------------------------------------------ EnvBase
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self.reset_state()
        out = self.builder.tensordict_entries(self.sim.observe(), self.episode_index)
        out.update(self._flags(False, False))
        return TensorDict(out, batch_size=[], device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = self.action_key  # the env's own (a spec may declare another, nested one)
        action = tensordict.get(key, None)
        if action is None:
            present = sorted(str(k) for k in tensordict.keys(True, True))
            raise KeyError(
                f"{type(self).__name__}.step: no action at {key!r} (the env's action key); "
                f"the input holds {present}"
            )
        success, truncated = self.step_state(action.detach().cpu().numpy())
        out = self.builder.tensordict_entries(self.sim.observe(), self.episode_index)
        out.update(self._flags(success, truncated))
        out["reward"] = torch.tensor([float(success)], dtype=torch.float32)
        return TensorDict(out, batch_size=[], device=self.device)

    def _set_seed(self, seed: int | None) -> int | None:
        """Restarts the episode stream: episode ``k`` gets ``episode_seed_of(seed, index_k)``."""
        self.stream.restart(seed)
        return seed

    def close(self, *, raise_if_closed: bool = True) -> None:
        sim = self.__dict__.get("sim")
        if sim is not None:
            sim.close()
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.sim!r})"
