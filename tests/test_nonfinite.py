"""Non-finite actions never reach the simulator, and a diverged policy never scores."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from dipole_trl.envs import make_base_env
from dipole_trl.envs.core import NonFiniteActionError
from dipole_trl.envs.tasks.close_box import CloseBoxEnv
from dipole_trl.evaluation.rollout import evaluate
from dipole_trl.keys import ACTION_CHUNK_KEY, PROPRIO_KEY


def test_the_simulator_refuses_a_nan_action_by_name():
    sim = CloseBoxEnv("L0", "iid", render=False)
    sim.reset(episode_seed=0)
    before = sim.data.qpos.copy()
    with pytest.raises(NonFiniteActionError, match=r"action: entries \[0, 8\] are not finite"):
        sim.step(np.array([np.nan, 0, 0.9, 1, 0, 0, 0, 0.04, np.inf]))
    np.testing.assert_array_equal(sim.data.qpos, before)  # nothing was simulated


def test_nan_in_mujoco_used_to_look_solved():
    # the failure this guards against: MuJoCo resets a state made unstable by NaN, and the
    # reset pose of close_box counts as a closed lid
    sim = CloseBoxEnv("L0", "iid", render=False)
    sim.reset(episode_seed=0)
    sim.data.mocap_pos[:] = np.nan
    import mujoco

    mujoco.mj_step(sim.model, sim.data, nstep=sim.SUBSTEPS)
    assert sim.data.warning[mujoco.mjtWarning.mjWARN_BADQPOS].number > 0
    assert sim._is_success()  # the reset pose: a closed lid, with nothing done


def test_unstable_physics_is_flagged_by_the_simulator():
    sim = CloseBoxEnv("L0", "iid", render=False)
    sim.reset(episode_seed=0)
    sim.data.qvel[:] = 1e30  # blows up within the step
    sim.step(sim.proprio())
    assert sim.unstable
    sim.reset(episode_seed=1)
    assert not sim.unstable


def test_the_env_ends_a_nan_step_as_a_diverged_failure():
    env = make_base_env("close_box", render=False, seed=0, end_on_success=False)
    td = env.reset()
    td["action"] = torch.full((9,), float("nan"))
    out = env.step(td)["next"]
    assert out["done"].item() and out["truncated"].item()
    assert out["diverged"].item() and not out["success"].item()
    assert out["reward"].item() == 0.0
    env.close()


class _NaNPolicy(torch.nn.Module):
    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        return torch.full((*proprio.shape[:-2], 8, 9), float("nan"))


def test_a_policy_of_nan_actions_scores_zero_and_is_counted_diverged():
    policy = TensorDictModule(_NaNPolicy(), in_keys=[PROPRIO_KEY], out_keys=[ACTION_CHUNK_KEY])
    result = evaluate(
        policy,
        task="close_box",
        num_trials=2,
        num_envs=2,
        progress=False,
        n_obs_steps=1,
        n_action_steps=8,
        image_size=32,
        num_points=64,
    )
    assert result["successes"] == 0
    assert result["diverged"] == 2
    assert result["mean_episode_length"] == 1.0
