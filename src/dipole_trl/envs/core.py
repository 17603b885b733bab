"""The simulator protocol every suite implements, and the seeded stream of episodes.

A *simulator core* is a MuJoCo task with no TorchRL or Gymnasium in it: it lays out an
episode from one integer seed, applies actions, says whether the task is solved, renders
its camera and knows its scripted expert. The adapters (:mod:`dipole_trl.envs.torchrl_env`,
:mod:`dipole_trl.envs.gym`) turn any core into an environment through one
:class:`~dipole_trl.envs.observation.ObservationBuilder`. Three suites implement it:
the tabletop tasks (:class:`~dipole_trl.envs.tabletop.TabletopSim`), MetaWorld
(:class:`~dipole_trl.envs.metaworld.MetaWorldSim`) and LIBERO
(:class:`~dipole_trl.envs.libero.LiberoSim`), all on :class:`SimulatorBase`, which holds
their shared constructor (level, split, variant, image size, render, expert).

What a core provides (``Da`` action size, ``Dp`` proprio size, ``H x W`` image)::

    task, level, split, variant      names (level "L0" | "L1" | "L2", split "iid" | "ood")
    action_low, action_high          float32 [Da]; actions are clipped to them
    proprio_dim, max_steps           Dp; control steps before the time limit
    workspace                        ((x0, y0, z0), (x1, y1, z1)) world-frame point crop
    reset(episode_seed, episode=None) lays out the episode of that seed; ``episode`` is
                                     its (stream seed, index) when the adapter knows
                                     them (LIBERO plays its official init states on
                                     the evaluation streams; the others ignore it)
    step(action) -> bool             one control step; True while the task is solved
    observe() -> dict of numpy       rgb uint8 [H, W, 3], depth float32 [H, W] (metres
                                     along the optical axis), intrinsics [3, 3],
                                     extrinsics [4, 4] camera-to-world, proprio [Dp];
                                     only proprio when built with render=False
    expert_action() -> [Da]          the scripted expert's next action
    unstable                         bool: the physics diverged this episode (optional)
    close()                          frees the renderer

Non-finite actions never reach the physics: ``step`` raises :class:`NonFiniteActionError`
(MuJoCo would reset the state, which can look like a solved task), and the adapters end
such an episode, or one whose physics went ``unstable``, as a failure marked ``diverged``.

Episodes: the adapters play episode ``offset + k * stride`` of the stream seeded with
``seed`` at their ``k``-th reset; its layout seed is :func:`episode_seed_of` and depends on
``(seed, index)`` alone, so parallel workers, resumed runs and both adapters agree.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Protocol, runtime_checkable

import numpy as np

from dipole_trl.envs.randomization import check_level, check_split

__all__ = [
    "EVAL_STREAM_OFFSET",
    "Simulator",
    "SimulatorBase",
    "EpisodeStream",
    "NonFiniteActionError",
    "check_finite_action",
    "episode_seed_of",
]


#: Evaluation streams start here: a run seeded with ``s`` (``0 <= s < 2**31``) trains on
#: stream ``s`` and is evaluated on stream ``EVAL_STREAM_OFFSET + s``
#: (:mod:`dipole_trl.evaluation.suite` states the rule). A suite with fixed evaluation
#: episodes (LIBERO's official init states) recognises an evaluation stream by it.
EVAL_STREAM_OFFSET = 2**31


class NonFiniteActionError(ValueError):
    """An action with NaN or infinite entries was given to a simulator."""


def check_finite_action(action: np.ndarray, name: str = "action") -> None:
    """Raises :class:`NonFiniteActionError` naming the entries of ``action`` that are not finite.

    Examples:
        >>> check_finite_action(np.zeros(3))
        >>> check_finite_action(np.array([0.0, np.nan, np.inf]))
        Traceback (most recent call last):
        ...
        dipole_trl.envs.core.NonFiniteActionError: action: entries [1, 2] are not finite (got [nan, inf]); a policy that diverged?
    """
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise NonFiniteActionError(
            f"{name}: entries {bad.tolist()} are not finite (got {a[bad].tolist()}); "
            "a policy that diverged?"
        )


def episode_seed_of(seed: int, index: int) -> int:
    """The layout seed of episode ``index`` of the stream seeded with ``seed``.

    Examples:
        >>> episode_seed_of(0, 1) == episode_seed_of(0, 1) != episode_seed_of(1, 0)
        True
    """
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, np.uint64)[0] >> 2)


@runtime_checkable
class Simulator(Protocol):
    """A simulator core (see the module docstring); adapters accept any object that has these."""

    task: str
    level: str
    split: str
    variant: str | None
    action_low: np.ndarray
    action_high: np.ndarray
    proprio_dim: int
    max_steps: int
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]]

    def reset(self, episode_seed: int, episode: tuple[int, int] | None = None) -> None: ...

    def step(self, action: np.ndarray) -> bool: ...

    def observe(self) -> dict[str, np.ndarray]: ...

    def expert_action(self) -> np.ndarray: ...

    def close(self) -> None: ...


class SimulatorBase(ABC):
    """The constructor both suites' simulator cores share: names, checks and the settings.

    A suite subclasses it, sets its class constants (``TASK``, ``MAX_STEPS``,
    ``WORKSPACE``, ``IMAGE_SIZE``) and writes two hooks: :meth:`_check_variant` (the
    zero-shot variants it accepts) and :meth:`_build` (its model, data and camera, from
    the attributes set here).

    Args:
        level: ``"L0"``, ``"L1"`` or ``"L2"``.
        split: ``"iid"`` or ``"ood"``.

    Keyword Args:
        image_size: side of the square RGB-D frames (``None``: the suite's ``IMAGE_SIZE``).
        variant: a zero-shot variant the suite accepts, or ``None``.
        render: ``False`` builds no camera (fast privileged rollouts).
        expert: ``True`` builds the scripted expert (:meth:`expert_action`).

    Raises:
        ValueError: unknown level, split or variant (the message lists the valid ones).
    """

    TASK: str = ""
    MAX_STEPS: int = 100
    IMAGE_SIZE: int = 256
    #: Resident memory one env of the suite holds, in GB, measured; 0: small beside the
    #: policy (the evaluation's lockstep batch is not checked against the machine's memory).
    ENV_MEMORY_GB: float = 0.0
    WORKSPACE: tuple[tuple[float, float, float], tuple[float, float, float]]

    def __init__(
        self,
        level: str = "L0",
        split: str = "iid",
        *,
        image_size: int | None = None,
        variant: str | None = None,
        render: bool = True,
        expert: bool = False,
    ) -> None:
        self.level, self.split = check_level(level), check_split(split)
        self.task = self.TASK
        self.variant = self._check_variant(variant)
        self.image_size = int(self.IMAGE_SIZE if image_size is None else image_size)
        self.render, self.expert = render, expert
        self.max_steps, self.workspace = self.MAX_STEPS, self.WORKSPACE
        #: MuJoCo found the simulation unstable during this episode (and reset it).
        self.unstable = False
        self._build()

    def _check_variant(self, variant: str | None) -> str | None:
        """``variant`` if the suite accepts it; raises ``ValueError`` naming the valid ones."""
        if variant is not None:
            raise ValueError(f"variant: got {variant!r} for {self.TASK}, expected None")
        return None

    @abstractmethod
    def _build(self) -> None:
        """Builds the suite's model, data and camera from the checked settings."""

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(task={self.TASK!r}, level={self.level!r}, "
            f"split={self.split!r}, image_size={self.image_size})"
        )


class EpisodeStream:
    """Which episodes an env plays: index ``offset + k * stride`` at its ``k``-th reset.

    Args:
        seed: seeds the stream (``None``: drawn from entropy).
        offset: index of the first episode (>= 0).
        stride: distance between the indices of consecutive episodes (>= 1).

    Raises:
        ValueError: a negative offset or a stride below 1.

    Examples:
        >>> stream = EpisodeStream(0, offset=1, stride=2)
        >>> [stream.next()[0] for _ in range(3)]
        [1, 3, 5]
        >>> stream.next()[1] == episode_seed_of(0, 7)
        True
    """

    def __init__(self, seed: int | None, offset: int = 0, stride: int = 1) -> None:
        if offset < 0 or stride < 1:
            raise ValueError(
                f"episode_offset / episode_stride: got {offset} / {stride}, "
                "expected an offset >= 0 and a stride >= 1"
            )
        self.offset, self.stride = int(offset), int(stride)
        self.restart(seed)

    def restart(self, seed: int | None) -> None:
        """Starts the stream again from its first episode, seeded with ``seed``."""
        self.seed = int(np.random.SeedSequence().entropy % 2**62) if seed is None else int(seed)
        self.count = 0

    def next(self) -> tuple[int, int]:
        """The next episode's ``(index, layout seed)``."""
        index = self.offset + self.count * self.stride
        self.count += 1
        return index, episode_seed_of(self.seed, index)
