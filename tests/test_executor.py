"""EpisodeExecutor: one history and chunk execution for the sim evaluation and the robot runner."""

from __future__ import annotations

import doctest

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from dipole_trl import executor as executor_module
from dipole_trl import make_policy
from dipole_trl.executor import CHUNK_MODES, EpisodeExecutor
from dipole_trl.keys import ACTION_CHUNK_KEY, ACTION_PRED_KEY, PROPRIO_KEY

TO, T, TA = 2, 8, 4


class _Clock(nn.Module):
    """Reads the episode's time from the proprio (``[B, To, 1]``) and writes it into its
    chunk: action ``j`` of a chunk is ``[time it was computed at, its own time]``."""

    in_keys, out_keys = [PROPRIO_KEY], [ACTION_PRED_KEY]

    def __init__(self):
        super().__init__()
        self.calls = []

    def forward(self, td):
        self.calls.append(td.get(PROPRIO_KEY)[:, :, 0].clone())
        now = td.get(PROPRIO_KEY)[:, -1, 0]
        j = torch.arange(T, dtype=torch.float32)
        pred = torch.stack([now[:, None].expand(-1, T), now[:, None] - (TO - 1) + j], -1)
        return td.set(ACTION_PRED_KEY, pred)


def _obs(times):
    return TensorDict(
        {PROPRIO_KEY: torch.tensor(times, dtype=torch.float32)[:, None]}, [len(times)]
    )


def _executor(mode, batch_size, policy=None):
    return EpisodeExecutor(
        _Clock() if policy is None else policy,
        n_obs_steps=TO,
        horizon=T,
        n_action_steps=TA,
        batch_size=batch_size,
        mode=mode,
        ensemble_decay=0.5,
    )


def test_docstring_examples_run():
    failed, attempted = doctest.testmod(executor_module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert attempted > 0 and failed == 0


@pytest.mark.parametrize("mode", CHUNK_MODES)
def test_a_batch_plays_each_episode_as_it_would_play_alone(mode):
    # two episodes in one batch; the second restarts at step 6 (inside a plain chunk):
    # each row's actions are those of a batch of one that restarts at the same step
    steps, restart = 14, 6
    batched = _executor(mode, 2)
    alone = [_executor(mode, 1), _executor(mode, 1)]
    clock = [0, 0]
    for t in range(steps):
        if t == restart:
            batched.reset(torch.tensor([False, True]))
            alone[1].reset()
            clock[1] = 0
        both = batched.act(_obs(clock))
        for i in range(2):
            assert torch.equal(both[i], alone[i].act(_obs([clock[i]]))[0]), (mode, t, i)
        # the action meant for now
        assert torch.allclose(both[:, 1], torch.tensor(clock, dtype=torch.float32))
        clock = [c + 1 for c in clock]
    # the restarted episode's first chunk saw its first frame repeated (the padding), in
    # a call for the whole batch
    assert [[5.0, 6.0], [0.0, 0.0]] in [c.tolist() for c in batched.policy.calls]


def test_plain_mode_calls_the_policy_once_per_chunk_for_the_whole_batch():
    policy = _Clock()
    executor = _executor("plain", 3, policy)
    actions = [executor.act(_obs([t, t, t])) for t in range(8)]
    assert executor.at_boundary  # two chunks done: the next act starts one
    actions = torch.stack([*actions, executor.act(_obs([8, 8, 8]))])
    assert not executor.at_boundary
    assert len(policy.calls) == 3 and {c.shape[0] for c in policy.calls} == {3}
    assert torch.equal(actions[:, 0, 0], torch.tensor([0.0] * 4 + [4.0] * 4 + [8.0]))
    ensemble = _executor("ensemble", 3)
    assert ensemble.at_boundary  # every step starts a chunk


def test_history_keys_are_stacked_and_other_keys_passed_as_they_are():
    seen = {}

    def chunk(proprio, expert):
        seen["proprio"], seen["expert"] = proprio.clone(), expert.clone()
        return expert.unsqueeze(-2).expand(-1, TA, -1)

    policy = TensorDictModule(chunk, in_keys=[PROPRIO_KEY, "expert_action"],
                              out_keys=[ACTION_CHUNK_KEY])  # fmt: skip
    executor = EpisodeExecutor(policy, n_obs_steps=3, n_action_steps=TA, batch_size=2)
    assert executor.history_keys == [PROPRIO_KEY]
    for t in range(5):
        obs = _obs([t, 10 + t]).set("expert_action", torch.full((2, 9), float(t)))
        action = executor.act(obs)
    assert seen["proprio"].shape == (2, 3, 1) and seen["expert"].shape == (2, 9)
    assert seen["proprio"][:, :, 0].tolist() == [[2.0, 3.0, 4.0], [12.0, 13.0, 14.0]]
    assert torch.equal(action, torch.full((2, 9), 4.0))
    with pytest.raises(
        KeyError, match="the policy reads .*expert_action.*: it is not in the observation"
    ):
        executor.act(_obs([5, 15]))
    with pytest.raises(ValueError, match=r"batch size \[3\], expected \[2\]"):
        executor.act(_obs([1, 2, 3]))


def test_chunks_of_the_wrong_shape_or_key_are_refused_by_name():
    short = TensorDictModule(lambda p: p[:, -1:].expand(-1, TA - 1, -1), in_keys=[PROPRIO_KEY],
                             out_keys=[ACTION_CHUNK_KEY])  # fmt: skip
    with pytest.raises(
        ValueError, match=r"'action_chunk': got shape \[1, 3, 1\], expected \[K=1, Ta=4"
    ):
        EpisodeExecutor(short, n_obs_steps=TO, n_action_steps=TA).act(_obs([0]))
    with pytest.raises(KeyError, match="needs the whole predicted chunk 'action_pred'"):
        EpisodeExecutor(short, n_obs_steps=TO, n_action_steps=TA, horizon=T,
                        mode="ensemble").act(_obs([0]))  # fmt: skip
    with pytest.raises(ValueError, match="mode: got 'smooth'"):
        EpisodeExecutor(short, n_obs_steps=TO, n_action_steps=TA, mode="smooth")
    with pytest.raises(ValueError, match="needs the policy's horizon"):
        EpisodeExecutor(short, n_obs_steps=TO, n_action_steps=TA, mode="async")
    with pytest.raises(ValueError, match="replan_margin: got 4, expected 1..3"):
        EpisodeExecutor(_Clock(), n_obs_steps=TO, n_action_steps=TA, horizon=T, mode="async",
                        replan_margin=4)  # fmt: skip


def test_a_non_finite_chunk_is_refused_only_when_asked():
    nan = TensorDictModule(lambda p: torch.full((p.shape[0], TA, 9), float("nan")),
                           in_keys=[PROPRIO_KEY], out_keys=[ACTION_CHUNK_KEY])  # fmt: skip
    assert torch.isnan(EpisodeExecutor(nan, n_obs_steps=1, n_action_steps=TA).act(_obs([0]))).all()
    refusing = EpisodeExecutor(nan, n_obs_steps=1, n_action_steps=TA, refuse_non_finite=True)
    with pytest.raises(FloatingPointError, match="non-finite action chunk"):
        refusing.act(_obs([0]))


# --------------------------------------------------------------------------- sim / robot parity
SMALL = dict(image_size=32, num_points=64, down_dims=(16, 32, 64), n_obs_steps=TO, horizon=T,
             n_action_steps=TA, sampler="ddim", num_inference_steps=2)  # fmt: skip


@pytest.mark.parametrize("mode", CHUNK_MODES)
def test_the_robot_runner_plays_the_sim_evaluation_action_for_action(mode):
    """The runner from raw frames (its camera pipeline, background thread in "async") and
    the lockstep evaluation on the same episodes: every policy call gets the same input,
    bit for bit, so every chunk and action is the same and so is every success."""
    pytest.importorskip("cv2")
    from dipole_trl.deploy import PolicyRunner, run_benchmark_episodes
    from dipole_trl.envs import task_class
    from dipole_trl.evaluation import evaluate

    seed, steps = 7, 12
    torch.manual_seed(0)
    policy = make_policy("dipole", action_dim=9, proprio_dim=9, **SMALL).eval()
    calls = []
    forward = policy.forward

    def record(td):
        calls.append(td.clone())
        out = forward(td)
        calls[-1].set("chosen", out.get(ACTION_PRED_KEY).clone())
        return out

    policy.forward = record
    result = evaluate(policy, task="close_box", num_trials=2, num_envs=1, seed=seed,
                      max_steps=steps, progress=False, mode=mode,
                      env_kwargs={"end_on_success": False})  # fmt: skip
    sim, calls[:] = list(calls), []
    runner = PolicyRunner(policy, mode=mode, workspace=task_class("close_box").WORKSPACE, seed=seed)
    with runner:
        mine = run_benchmark_episodes(runner, task="close_box", episodes=2, seed=seed,
                                      max_steps=steps, warmup=False)  # fmt: skip
    expected_calls = {"plain": 2 * steps // TA, "ensemble": 2 * steps}.get(mode)
    assert len(calls) == len(sim) and (expected_calls is None or len(sim) == expected_calls)
    for a, b in zip(sim, calls, strict=True):
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in b.keys(True, True):
            assert torch.equal(a.get(key), b.get(key)), (mode, key)
    assert mine["successes"] == result["successes"]
    assert mine["mean_episode_length"] == result["mean_episode_length"] == steps
