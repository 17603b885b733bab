"""Tests of the simulator layer: the core protocol, EnvOptions, and the two adapters."""

from __future__ import annotations

import doctest

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.data import Composite

from dipole_trl.envs import (
    EnvOptions,
    EpisodeStream,
    SimEnv,
    Simulator,
    core,
    episode_seed_of,
    make,
    make_base_env,
    make_env,
    make_sim,
    observation,
    options,
    tabletop,
    torchrl_env,
)
from dipole_trl.keys import DEPTH_KEY, POINT_CLOUD_KEY, PROPRIO_KEY, RGB_KEY


def test_tabletop_core_implements_the_protocol_without_torchrl():
    sim = make_sim("close_box", "L1", "ood", EnvOptions(image_size=24, expert=True))
    assert isinstance(sim, Simulator) and not isinstance(sim, torch.nn.Module)
    sim.reset(episode_seed=5)
    obs = sim.observe()
    assert obs["rgb"].shape == (24, 24, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (24, 24) and obs["depth"].dtype == np.float32
    assert obs["intrinsics"].shape == (3, 3) and obs["extrinsics"].shape == (4, 4)
    assert obs["proprio"].shape == (sim.proprio_dim,)
    assert sim.expert_action().shape == sim.action_low.shape == (9,)
    assert sim.step(sim.expert_action()) is False  # the lid starts wide open
    sim.close()


def test_the_same_episode_seed_gives_the_same_core_state():
    a, b = (make_sim("stack_cube", "L2", "iid", EnvOptions(render=False)) for _ in range(2))
    a.reset(123)
    b.reset(123)
    assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(
        a.model.cam_pos, b.model.cam_pos
    )
    b.reset(124)
    assert not np.array_equal(a.data.qpos, b.data.qpos)


def test_episode_stream_offsets_and_strides_split_one_stream():
    whole = EpisodeStream(7)
    seeds = [whole.next()[1] for _ in range(6)]
    even, odd = EpisodeStream(7, 0, 2), EpisodeStream(7, 1, 2)
    assert [even.next()[1] for _ in range(3)] == seeds[0::2]
    assert [odd.next()[1] for _ in range(3)] == seeds[1::2]
    assert seeds[4] == episode_seed_of(7, 4)
    with pytest.raises(ValueError, match="stride"):
        EpisodeStream(0, 0, 0)


@pytest.mark.parametrize("factory", [make_env, make_base_env])
def test_an_unknown_option_is_refused_by_name_listing_the_valid_ones(factory):
    with pytest.raises(TypeError, match=r"'num_point'.*'num_points'"):
        factory("close_box", num_point=64)


def test_options_object_and_keywords_build_the_same_env():
    opts = EnvOptions(image_size=24, num_points=32, seed=4)
    a = make_env("close_box", "L0", "iid", opts).reset()
    b = make_env("close_box", "L0", "iid", image_size=24, num_points=32, seed=4).reset()
    c = make_env("close_box", "L0", "iid", opts, seed=5).reset()
    assert torch.equal(a[RGB_KEY], b[RGB_KEY]) and torch.equal(
        a[POINT_CLOUD_KEY], b[POINT_CLOUD_KEY]
    )
    assert not torch.equal(a[RGB_KEY], c[RGB_KEY])
    with pytest.raises(ValueError, match="image_size"):
        EnvOptions(image_size=0)


def test_torchrl_and_gymnasium_adapters_give_identical_observations():
    """Same task, seed and actions: every entry of the two APIs is equal, step by step."""
    kwargs = dict(image_size=32, num_points=48)
    trl = make_env("pick_juice", "L2", "ood", seed=11, expert=True, **kwargs)
    gym_env = gym.make("dipole_trl/PickJuice-L2-OOD-v5", **kwargs)
    td = trl.reset()
    obs, info = gym_env.reset(seed=11)
    assert info["episode_seed"] == trl.base_env.episode_seed == episode_seed_of(11, 0)
    for _ in range(6):
        for name, value in obs.items():
            np.testing.assert_array_equal(value, td["observation", name].numpy(), err_msg=name)
        action = td["expert_action"]
        td["action"] = action
        td = trl.step(td)["next"]
        obs, reward, terminated, truncated, info = gym_env.step(action.numpy())
        assert info["success"] == td["success"].item()
    assert set(obs) == {k[1] for k in td.keys(True, True) if k[0] == "observation"}
    trl.close()
    gym_env.close()


def test_adapter_reaches_the_core_and_writes_its_settings():
    env = make_base_env("close_box", render=False, seed=0)
    assert isinstance(env, SimEnv) and env.model is env.sim.model
    env.MAX_TRANSLATION = 1.0  # a core setting, set through the adapter
    assert env.sim.MAX_TRANSLATION == 1.0 and type(env.sim).MAX_TRANSLATION == 0.04
    env.end_on_success = False  # an adapter setting stays on the adapter
    assert "end_on_success" not in vars(env.sim)
    with pytest.raises(AttributeError):
        env.no_such_attribute  # noqa: B018


def test_render_false_gives_proprio_only_and_no_point_cloud():
    env = make_env("close_box", render=False, seed=0)
    td = env.reset()
    assert PROPRIO_KEY in td.keys(True) and DEPTH_KEY not in td.keys(True)
    assert POINT_CLOUD_KEY not in td.keys(True)


@pytest.mark.parametrize("module", [core, options, observation, torchrl_env, tabletop, make])
def test_docstring_examples_run(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0 and result.attempted > 0


def test_the_env_reads_its_own_action_key_and_names_a_missing_action():
    env = make_base_env("close_box", render=False, seed=0)
    spec = env.action_spec.clone()
    # an env whose action lives at a nested key (a multi-agent layout, say)
    env.full_action_spec = Composite(agent=Composite(move=spec))
    assert env.action_key == ("agent", "move")
    td = env.reset()
    td["agent", "move"] = spec.zero()
    out = env.step(td)
    assert out["next", "observation", "proprio"].shape == (9,)
    with pytest.raises(KeyError, match=r"SimEnv.step: no action at .*'agent.*'move.*the env.*action key"):
        env.step(env.reset())
