"""DART: demonstrations whose execution is perturbed and whose labels correct it.

Laskey et al. (2017), "DART: Noise Injection for Robust Imitation Learning": the expert's
action is executed with Gaussian noise added, while the *label* stored for each visited
state is the expert's own (clean) action there. The states then spread around the plan,
and each label says how the expert gets back onto it from there, so a policy cannot
learn the path from the hand's pose alone (the copycat shortcut measured on the pick
tasks, ``docs/results.md``).

:class:`DartExpertPolicy` is the collector's policy of :mod:`dipole_trl.data.generate`
with ``--dart-noise SIGMA``: it reads the env's ``"expert_action"`` and writes
``"action"`` = expert action + noise on its first three entries (the commanded position
on the tabletop tasks, its displacement on MetaWorld's). The tabletop expert continues
from the executed command (:meth:`~dipole_trl.envs.experts.WaypointExpert.act`), so the
next ``"expert_action"`` is the correction; the generator stores ``"expert_action"`` as
the episode's ``"action"``. The noise of step ``t`` of attempt ``a`` is drawn from
``numpy.random.default_rng([seed, a, t])``: the same whatever the worker count and
after a resume.

``steps = K > 0`` perturbs only the first ``K`` control steps of each episode (the pick
tasks' approach: the expert reaches the point above the object after a median 15 steps,
11-20, on 20 ``pick_soup`` L1 layouts, and the grasp height after 22:
``python -m dipole_trl.diagnostics.dart_expert``), so the
states spread where the policy must read the scene to choose its path, while the grasp
and what follows stay clean (20 mm of noise on every step costs the expert all its grasps).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from dipole_trl.envs.observation import EPISODE_KEY, EXPERT_ACTION_KEY
from dipole_trl.keys import ACTION_KEY, STEP_COUNT_KEY

__all__ = ["DartExpertPolicy", "STEP_COUNT_KEY", "NOISY_DIMS"]

#: The action entries perturbed: the commanded position (x, y, z).
NOISY_DIMS = 3


class DartExpertPolicy(TensorDictModuleBase):
    """Executes the expert's action with Gaussian noise on its position (DART).

    Args:
        noise: standard deviation of the noise on each of x, y, z, metres (>= 0; 0 copies
            the expert's action).
        seed: the demonstration stream's seed (``--seed`` of the generator).
        steps: perturb only steps ``0 .. steps - 1`` of each episode; 0: every step.

    Reads ``"expert_action"`` [*B, Da], ``"episode_index"`` [*B, 1] and ``"step_count"``
    [*B, 1]; writes ``"action"`` [*B, Da].

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"expert_action": torch.zeros(9),
        ...                  "episode_index": torch.tensor([3]), "step_count": torch.tensor([5])})
        >>> a = DartExpertPolicy(0.005, seed=42)(td)["action"]
        >>> bool((a[:3] != 0).all()), bool((a[3:] == 0).all())
        (True, True)
        >>> b = DartExpertPolicy(0.005, seed=42)(td.clone())["action"]
        >>> bool((a == b).all())
        True
        >>> late = DartExpertPolicy(0.005, seed=42, steps=5)(td.clone())["action"]
        >>> bool((late == 0).all())                     # step 5: past the perturbed steps
        True
    """

    def __init__(self, noise: float, seed: int, steps: int = 0) -> None:
        super().__init__()
        if not noise >= 0.0:
            raise ValueError(f"dart noise: got {noise!r}, expected a standard deviation >= 0")
        if not (isinstance(steps, int) and steps >= 0):
            raise ValueError(f"dart steps: got {steps!r}, expected an integer >= 0 (0: every step)")
        self.noise, self.seed, self.steps = float(noise), int(seed), steps
        self.in_keys = [EXPERT_ACTION_KEY, EPISODE_KEY, STEP_COUNT_KEY]
        self.out_keys = [ACTION_KEY]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(EXPERT_ACTION_KEY).clone()
        if self.noise > 0.0:
            flat = action.reshape(-1, action.shape[-1])
            attempts = tensordict.get(EPISODE_KEY).reshape(-1).tolist()
            counts = tensordict.get(STEP_COUNT_KEY).reshape(-1).tolist()
            for row, (attempt, step) in enumerate(zip(attempts, counts, strict=True)):
                if 0 < self.steps <= step:
                    continue
                draw = np.random.default_rng([self.seed, int(attempt), int(step)])
                noise = draw.normal(0.0, self.noise, NOISY_DIMS)
                flat[row, :NOISY_DIMS] += torch.as_tensor(noise, dtype=flat.dtype)
            action = flat.reshape(action.shape)
        return tensordict.set(ACTION_KEY, action)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(noise={self.noise}, seed={self.seed}, steps={self.steps})"
