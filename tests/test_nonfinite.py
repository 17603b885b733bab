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
    # MuJoCo warns and resets (MuJoCo 4 names the bad qpos, 3.17 the bad qacc it leads to)
    bad = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQACC)
    assert any(sim.data.warning[w].number > 0 for w in bad)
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


# ------------------------------------------------------------------ the rest of the stack
def test_the_gym_adapter_ends_a_nan_step_as_a_diverged_failure():
    pytest.importorskip("gymnasium")
    from dipole_trl.envs.gym import SimGymEnv

    env = SimGymEnv("close_box", image_size=32, num_points=64)
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(np.full(9, np.nan))
    assert (reward, terminated, truncated) == (0.0, False, True)
    assert info == {"success": False, "diverged": True}
    env.close()


def test_the_metaworld_simulator_refuses_a_nan_action_by_name():
    pytest.importorskip("metaworld")
    from dipole_trl.envs.metaworld import metaworld_task_class

    sim = metaworld_task_class("metaworld/box-close")("L0", render=False)
    sim.reset(0)
    with pytest.raises(NonFiniteActionError, match=r"action: entries \[3\] are not finite"):
        sim.step(np.array([0.0, 0.0, 0.0, np.nan]))
    assert sim.step(np.zeros(4)) in (True, False) and not sim.unstable
    sim.close()


def test_a_checkpoint_with_nan_weights_scores_zero_through_evaluate_checkpoint(tmp_path):
    """The failure as found: evaluate_checkpoint.py on a NaN checkpoint reported 2 / 2."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from dipole_trl import make_policy
    from dipole_trl.checkpoint import save_checkpoint

    policy = make_policy(
        "dipole", action_dim=9, proprio_dim=9, image_size=32, num_points=64,
        down_dims=(16, 32, 64), n_obs_steps=2, horizon=8, n_action_steps=4,
        sampler="ddim", num_inference_steps=2,
    )  # fmt: skip
    policy.set_normalization(
        {"action": {"min": -torch.ones(9), "max": torch.ones(9)},
         ("observation", "proprio"): {"min": -torch.ones(9), "max": torch.ones(9)}}
    )  # fmt: skip
    with torch.no_grad():
        for p in policy.parameters():
            p.fill_(float("nan"))
    ckpt = save_checkpoint(
        tmp_path / "nan.pt",
        {"policy": policy.config.to_dict(), "model": policy.state_dict(), "ema": None,
         "config": {"task": "close_box", "level": "L0", "seed": 42}},
    )  # fmt: skip
    recipe = Path(__file__).resolve().parents[1] / "recipes" / "evaluate_checkpoint.py"
    cmd = [sys.executable, str(recipe), str(ckpt), "--split", "iid", "--trials", "2",
           "--envs", "2", "--out", str(tmp_path / "ev")]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (row,) = json.loads((tmp_path / "ev" / "results.json").read_text())["rows"]
    assert row["successes"] == 0 and row["diverged"] == 2
    assert "0 / 2 (2 diverged)" in proc.stdout
