"""Tests of dipole_trl.evaluation: eval envs with history, collector evaluation, blind replay, tables."""

from __future__ import annotations

import doctest
import json
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from dipole_trl import make_policy
from dipole_trl.envs import make_base_env
from dipole_trl.evaluation import (
    blind_replay,
    evaluate,
    make_eval_env,
    make_policy_env,
    mean_action_sequence,
    plot_success,
    results_table,
)
from dipole_trl.evaluation.loops import _run
from dipole_trl.executor import EpisodeExecutor
from dipole_trl.keys import ACTION_CHUNK_KEY, POINT_CLOUD_KEY, POINT_COLOR_KEY, PROPRIO_KEY, RGB_KEY

IMAGE, POINTS, TO, TA = 32, 64, 2, 4


@pytest.fixture(autouse=True)
def _one_thread():
    # tiny convolutions: on a shared 2-core machine one thread avoids OpenMP contention
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


RESULT_KEYS = {
    "task",
    "level",
    "split",
    "masked",
    "trials",
    "successes",
    "success_rate",
    "mean_episode_length",
    "seconds",
}


def _make_oracle(n_action_steps: int = TA, calls: list | None = None) -> TensorDictModule:
    """Writes the scripted expert's current action, repeated, as the chunk to execute
    (``calls`` collects the batch size of every query)."""

    def chunk(expert_action):
        if calls is not None:
            calls.append(expert_action.shape[0])
        return (
            expert_action.unsqueeze(-2).expand(*expert_action.shape[:-1], n_action_steps, 9).clone()
        )

    return TensorDictModule(chunk, in_keys=["expert_action"], out_keys=["action_chunk"])


def _executor(actor, num_envs: int) -> EpisodeExecutor:
    """The lockstep loop's executor for ``actor`` on ``num_envs`` sub-envs (plain chunks)."""
    return EpisodeExecutor(actor, n_obs_steps=TO, n_action_steps=TA, batch_size=num_envs)


def _evaluate_oracle(oracle=None, *, num_trials=6, num_envs=3, env_kwargs=None, **kwargs):
    """The expert-reading oracle evaluated on close_box at the tiny observation sizes."""
    return evaluate(
        _make_oracle() if oracle is None else oracle,
        task="close_box",
        num_trials=num_trials,
        num_envs=num_envs,
        n_obs_steps=TO,
        n_action_steps=TA,
        image_size=IMAGE,
        num_points=POINTS,
        env_kwargs={"expert": True, **(env_kwargs or {})},
        progress=False,
        **kwargs,
    )


def _make_tiny_policy(name: str = "dipole"):
    return make_policy(
        name,
        action_dim=9,
        proprio_dim=9,
        image_size=IMAGE,
        num_points=POINTS,
        down_dims=(16, 32, 64),
        num_inference_steps=2,
        n_obs_steps=TO,
        horizon=8,
        n_action_steps=TA,
    )


def _expert_episode_actions(seed: int, index: int) -> torch.Tensor:
    """The expert's actions on episode ``index`` of stream ``seed`` (no camera)."""
    env = make_base_env(
        "close_box", "L0", "iid", render=False, expert=True, seed=seed, episode_offset=index
    )
    env.reset_state()
    actions = []
    for _ in range(env.MAX_STEPS):
        a = env.expert_action()
        actions.append(a)
        success, truncated = env.step_state(a)
        if success or truncated:
            break
    assert success, "the expert should close the lid"
    return torch.as_tensor(np.stack(actions))


# --------------------------------------------------------------------------- history
def _expert_rollout(n_obs_steps):
    """45 expert steps on 2 sub-envs of stream 4, whose first episodes end at different
    steps (34, 31): sub-envs reset at different steps (auto-reset of ``env.rollout``)."""
    env = make_eval_env(
        "close_box",
        num_envs=2,
        n_obs_steps=n_obs_steps,
        image_size=IMAGE,
        num_points=POINTS,
        seed=4,
        expert=True,
        end_on_success=True,
    )
    actor = TensorDictModule(lambda a: a.clone(), in_keys=["expert_action"], out_keys=["action"])
    try:
        reset = env.reset()
        rollout = env.rollout(
            45, actor, break_when_any_done=False, tensordict=reset.clone(), auto_reset=False
        )
    finally:
        env.close()
    done = rollout["next", "done"].squeeze(-1)
    first_done = [int(done[i].nonzero()[0]) for i in range(2)]
    assert first_done[0] != first_done[1], "the test needs sub-envs that reset at different steps"
    return reset, rollout, first_done


def test_history_pads_at_reset_and_shifts_with_staggered_resets():
    # in-place CatFrames: ("observation", name) [K, To, ...], the current frame last
    td, rollout, first_done = _expert_rollout(n_obs_steps=3)
    for key in (RGB_KEY, POINT_CLOUD_KEY, POINT_COLOR_KEY, PROPRIO_KEY):
        hist = td[key]
        assert hist.shape[:2] == (2, 3)
        assert (hist == hist[:, -1:]).all(), "reset history repeats the first frame"
    is_init = rollout["is_init"].squeeze(-1)
    assert is_init[:, 0].all() and is_init[0, first_done[0] + 1] and is_init[1, first_done[1] + 1]
    for key in (PROPRIO_KEY, RGB_KEY, POINT_CLOUD_KEY, POINT_COLOR_KEY):
        hist = rollout[key]
        now = hist[:, :, -1]
        for i in range(2):
            for t in range(1, rollout.shape[1]):
                if is_init[i, t]:
                    assert (hist[i, t] == now[i, t].unsqueeze(0)).all(), f"{key} env {i} step {t}"
                else:
                    assert (hist[i, t, :-1] == hist[i, t - 1, 1:]).all(), f"{key} env {i} step {t}"
    # a new episode really started: its first frame differs from the last one before it
    i, t = 0, first_done[0] + 1
    assert not torch.equal(rollout[PROPRIO_KEY][i, t, -1], rollout[PROPRIO_KEY][i, t - 1, -1])


def test_in_place_catframes_holds_through_staggered_resets():
    # TorchRL's CatFrames writing the history at the observation's own key, on a batch
    # whose sub-envs reset at different steps, gives at every step the last To frames of
    # the episode (the first repeated after a reset), built here from the current frames
    # of the same episodes; the evaluation's EpisodeExecutor keeps the same history
    keys = (RGB_KEY, POINT_CLOUD_KEY, POINT_COLOR_KEY, PROPRIO_KEY)
    _, stacked, _ = _expert_rollout(n_obs_steps=3)
    _, frames, _ = _expert_rollout(n_obs_steps=None)
    assert torch.equal(stacked["next", "done"], frames["next", "done"])
    is_init = frames["is_init"].squeeze(-1)
    executor = EpisodeExecutor(
        TensorDictModule(lambda x: x, in_keys=[PROPRIO_KEY], out_keys=["unused"]),
        n_obs_steps=3,
        n_action_steps=1,
        batch_size=2,
        in_keys=keys,
    )
    for t in range(frames.shape[1]):
        executor.reset(is_init[:, t])
        executor.observe(frames[:, t])
        for key in keys:
            now = frames[key]
            expected = []
            for i in range(2):
                start = int(is_init[i, : t + 1].nonzero()[-1])  # this episode's first step
                steps = [max(start, s) for s in range(t - 2, t + 1)]
                expected.append(now[i, steps])
            expected = torch.stack(expected)
            assert stacked[key][:, t].shape == expected.shape == (2, 3, *now.shape[2:])
            assert torch.equal(stacked[key][:, t], expected), (key, t)
            assert torch.equal(executor.history[key], expected), (key, t)


def test_readme_multistep_actor_wrapper_line_runs_on_a_policy_env():
    from torchrl.modules import MultiStepActorWrapper

    from dipole_trl.keys import ACTION_CHUNK_KEY

    policy = make_policy(
        "dipole", action_dim=9, proprio_dim=9, image_size=IMAGE, num_points=POINTS,
        n_obs_steps=TO, down_dims=(16, 32, 64), num_inference_steps=2,
    ).eval()
    env = make_policy_env("close_box", policy, num_envs=2)
    try:
        # the README's line, as printed
        actor = MultiStepActorWrapper(policy, n_steps=policy.n_action_steps)
        rollout = env.rollout(2 * TA, actor)
    finally:
        env.close()
    assert rollout["action"].shape == (2, 2 * TA, 9)
    assert rollout[RGB_KEY].shape == (2, 2 * TA, TO, 3, IMAGE, IMAGE)
    # one policy call per chunk: the Ta actions of a chunk are executed in order
    for start in (0, TA):
        chunk = rollout[ACTION_CHUNK_KEY][:, start]
        assert torch.equal(rollout["action"][:, start : start + TA], chunk)
    assert not torch.equal(rollout[ACTION_CHUNK_KEY][:, 0], rollout[ACTION_CHUNK_KEY][:, TA])


# --------------------------------------------------------------------------- evaluation
def test_episodes_of_sub_envs_are_disjoint_and_counted_once():
    env = make_eval_env(
        "close_box",
        num_envs=3,
        image_size=IMAGE,
        num_points=POINTS,
        seed=5,
        expert=True,
        max_steps=5,
    )
    try:
        counter = _run(env, _executor(_make_oracle(), 3), num_trials=7, desc="", progress=False)
    finally:
        env.close()
    assert sorted(counter.success) == list(range(7))
    # the counted episode k is the env's own episode k: no trial is played twice
    assert counter.index_seen == {k: k for k in range(7)}
    assert all(length == 5 for length in counter.length.values())
    # a stream shifted by an extra reset is refused, not silently counted
    env = make_eval_env(
        "close_box",
        num_envs=2,
        image_size=IMAGE,
        num_points=POINTS,
        seed=5,
        expert=True,
        max_steps=3,
    )
    try:
        env.reset()
        with pytest.raises(RuntimeError, match="episode 0 was expected"):
            _run(env, _executor(_make_oracle(), 2), num_trials=2, desc="", progress=False)
    finally:
        env.close()


def test_oracle_policy_succeeds_on_close_box():
    result = _evaluate_oracle()
    assert RESULT_KEYS <= set(result)
    assert result["trials"] == 6
    assert result["success_rate"] >= 0.8, result
    assert 10 < result["mean_episode_length"] < 80
    json.dumps(result)


def _oracle_counter(num_envs: int, end_on_success: bool, calls: list, num_trials: int = 6):
    """The oracle's episodes on stream 10_002 through ``_run``: the counter (per-episode
    success, length and the env's own episode index)."""
    env = make_eval_env(
        "close_box",
        num_envs=num_envs,
        image_size=IMAGE,
        num_points=POINTS,
        seed=10_002,  # a stream whose episodes end at different steps
        expert=True,
        end_on_success=end_on_success,
    )
    try:
        executor = _executor(_make_oracle(calls=calls), num_envs)
        return _run(env, executor, num_trials=num_trials, desc="", progress=False)
    finally:
        env.close()


def test_batch_stays_full_through_resets_at_different_steps():
    calls = {}
    counters = {}
    for num_envs, end_on_success in ((3, True), (3, False), (1, True)):
        calls[num_envs, end_on_success] = []
        counters[num_envs, end_on_success] = _oracle_counter(
            num_envs, end_on_success, calls[num_envs, end_on_success]
        )
    early = counters[3, True]
    lengths = sorted(early.length.values())
    assert sum(early.success.values()) >= 5 and len(set(lengths)) > 2, lengths
    assert any(n % TA for n in lengths), "the test needs episodes that end inside a chunk"
    # every policy call holds the whole batch, also after resets at different steps
    assert set(calls[3, True]) == {3} and set(calls[3, False]) == {3}
    # each episode is the one it would be alone (num_envs=1) or played to the time limit
    for other in ((3, False), (1, True)):
        assert counters[other].success == early.success, other
        assert counters[other].length == early.length, other
    assert sorted(early.success) == list(range(6)) and early.index_seen == {k: k for k in range(6)}
    # the episodes as the evaluation played them before its loop ran on EpisodeExecutor
    assert early.length == {0: 43, 1: 44, 2: 37, 3: 41, 4: 39, 5: 45} and all(
        early.success.values()
    )
    # ending at success makes fewer calls than playing every episode to the time limit
    assert len(calls[3, True]) < len(calls[3, False])


def _recorded_evaluation(name="dipole", **kwargs):
    """``evaluate`` of a tiny untrained policy (weights of seed 0) and every chunk it chose."""
    torch.manual_seed(0)
    policy = _make_tiny_policy(name)
    chunks = []
    forward = policy.forward

    def record(td):
        out = forward(td)
        chunks.append(out[ACTION_CHUNK_KEY].clone())
        return out

    policy.forward = record
    result = evaluate(policy, task="close_box", seed=1, progress=False, **kwargs)
    return result, chunks


def test_evaluation_actions_are_those_pinned_before_the_episode_executor():
    # numbers of the lockstep loop as it was before EpisodeExecutor (the history layer
    # ("history", name) of the eval env, HistoryReader): episodes 0 and 2 on sub-env 0,
    # episode 1 on sub-env 1, whose later rows are a parked sub-env's (not pinned)
    result, chunks = _recorded_evaluation(num_trials=3, num_envs=2, max_steps=12)
    assert (result["trials"], result["successes"], result["mean_episode_length"]) == (3, 0, 12)
    assert len(chunks) == 6 and {c.shape for c in chunks} == {(2, TA, 9)}
    first = [0.757189, -1.0, -0.975937, -0.992732, 1.0, 0.818698, 0.918368, -0.118029, -0.67799]
    assert torch.allclose(chunks[0][0, 0], torch.tensor(first), atol=1e-4)
    sub_env_0 = torch.stack([c[0] for c in chunks]).double()
    sub_env_1 = torch.stack([c[1] for c in chunks[:3]]).double()
    # 100 DDPM steps carry float rounding into the chunks: on an AVX-512 CPU with one torch
    # thread sub-env 0 sums to -2.9891 and 159.334 in absolute value (-2.9858 and 159.343
    # with two threads there, and on AVX2), while a chunk of another episode or sub-env
    # differs by units (the per-chunk sums span -4.7 to 4.9)
    assert math.isclose(sub_env_0.sum().item(), -2.9858164275065064, abs_tol=0.05)
    assert math.isclose(sub_env_0.abs().sum().item(), 159.3428851654753, abs_tol=0.05)
    assert math.isclose(sub_env_1.sum().item(), 4.014774639625102, abs_tol=0.05)
    assert math.isclose(sub_env_1.abs().sum().item(), 80.05064091505483, abs_tol=0.05)


@pytest.mark.parametrize(
    ("name", "counted"),
    [("dipole", {(2, 67.8), (3, 67.2)}), ("pc_dp3", {(1, 76.8)})],
)
def test_evaluation_successes_are_those_pinned_before_the_episode_executor(name, counted):
    # whole episodes of two untrained smoke-sized policies (13-18 s each on 2 cores), as
    # the lockstep loop counted them before EpisodeExecutor: episodes that end at a
    # success inside a chunk, parked sub-envs, restarts at boundaries. An untrained
    # policy's thrashing is chaotic, so the float rounding of the CPU's kernels shows in
    # dipole's count: on MuJoCo 3.17.0 it counted (2, 67.8) on CPUs with AVX-512 and
    # (3, 67.2) on an AVX2-only AMD EPYC (on MuJoCo 4.x: (3, 66.4)); pc_dp3 counts
    # (1, 76.8) on all of them
    result, _ = _recorded_evaluation(name, num_trials=5, num_envs=2)
    assert (result["successes"], result["mean_episode_length"]) in counted


def test_ending_at_success_counts_what_playing_to_the_limit_counts():
    # the default (end_on_success=True) against latched success played to the time limit,
    # for a stochastic policy: with one episode per sub-env both runs draw the same noise
    # at the same boundaries, so the counted episodes are the same, not only alike
    torch.manual_seed(0)
    policy = _make_tiny_policy()  # untrained: its thrashing closes the lid at times
    results = [
        evaluate(
            policy,
            task="close_box",
            num_trials=4,
            num_envs=4,
            seed=1,
            env_kwargs=kwargs,
            progress=False,
        )
        for kwargs in ({}, {"end_on_success": False})
    ]
    assert 0 < results[0]["successes"] and results[0]["mean_episode_length"] < 80
    for k in ("trials", "successes", "mean_episode_length"):
        assert results[0][k] == results[1][k], k


def test_evaluation_keeps_the_callers_thread_count():
    # TorchRL's batched-env close() adds its sub-envs to the thread count, also for
    # SerialEnv; an evaluation at 1 thread that came back at 3 changed the next one's
    # numbers (and with them an untrained policy's episodes: 44.75 against 46.25 steps)
    assert torch.get_num_threads() == 1  # the _one_thread fixture
    policy = _make_tiny_policy()
    evaluate(policy, task="close_box", num_trials=3, num_envs=3, max_steps=8, progress=False)
    assert torch.get_num_threads() == 1
    actions = torch.zeros(8, policy.config.action_dim)
    blind_replay(actions, task="close_box", num_trials=3, num_envs=3, max_steps=8, progress=False)
    assert torch.get_num_threads() == 1
    for parallel in (False, True):  # the env itself restores it, whoever closes it
        env = make_eval_env(
            "close_box",
            num_envs=2,
            n_obs_steps=1,
            image_size=IMAGE,
            num_points=POINTS,
            parallel=parallel,
        )
        env.reset()
        env.close()
        assert torch.get_num_threads() == 1, parallel


def test_untrained_policy_is_counted_masking_restored_and_video_written(tmp_path):
    policy = _make_tiny_policy()
    policy.train()
    result = evaluate(
        policy,
        task="close_box",
        num_trials=3,
        num_envs=2,
        seed=1,
        masked_modality="rgb",
        max_steps=6,
        video_dir=tmp_path / "videos",
        num_videos=1,
        progress=False,
    )
    assert policy.masked_modality == "none" and policy.training
    assert result["trials"] == 3 and result["masked"] == "rgb"
    assert 0.0 <= result["success_rate"] <= 1.0 and math.isfinite(result["success_rate"])
    assert result["mean_episode_length"] == 6  # the lid never closes in 6 steps
    assert len(result["videos"]) == 1
    video = tmp_path / "videos" / "close_box_L0_iid_rgb_ep000.mp4"
    assert video.is_file() and video.stat().st_size > 1000
    json.dumps(result)


def test_masking_needs_an_encoder():
    with pytest.raises(ValueError, match="needs a policy with a masked"):
        evaluate(
            _make_oracle(), task="close_box", num_trials=1, masked_modality="rgb", progress=False
        )
    with pytest.raises(ValueError, match="masked_modality"):
        evaluate(
            _make_tiny_policy(),
            task="close_box",
            num_trials=1,
            masked_modality="depth",
            progress=False,
        )


def test_a_policy_reading_a_missing_observation_is_refused_by_name():
    policy = make_policy(
        "dipole",
        action_dim=9,
        proprio_dim=9,
        image_size=IMAGE,
        num_points=POINTS,
        down_dims=(16, 32, 64),
        n_obs_steps=TO,
        horizon=8,
        n_action_steps=TA,
        rgb_key=("observation", "wrist_rgb"),
    )
    with pytest.raises(KeyError, match="wrist_rgb"):
        evaluate(policy, task="close_box", num_trials=1, num_envs=1, progress=False)


@pytest.mark.slow
def test_parallel_env_matches_serial():
    results = [
        _evaluate_oracle(num_trials=4, num_envs=2, seed=2, parallel=parallel)
        for parallel in (False, True)
    ]
    assert results[0]["successes"] == results[1]["successes"]
    assert results[0]["mean_episode_length"] == results[1]["mean_episode_length"]


# --------------------------------------------------------------------------- blind baseline
def test_mean_action_sequence_pads_with_last_action_and_normalises_quaternions():
    a = torch.tensor([[0.0] * 3 + [1.0, 0, 0, 0] + [0.0, 0.0]] * 2)
    b = torch.tensor([[2.0] * 3 + [0.0, 0, 0, 1.0] + [0.04, 0.04]] * 4)
    mean = mean_action_sequence([a, b])
    assert mean.shape == (4, 9)
    assert torch.allclose(mean[:, :3], torch.ones(4, 3))
    assert torch.allclose(mean[:, 3:7].norm(dim=-1), torch.ones(4))
    assert torch.allclose(mean[:, 3], mean[:, 6])
    with pytest.raises(ValueError, match="Da"):
        mean_action_sequence([a, torch.zeros(3, 7)])


def test_blind_replay_of_a_constructed_sequence():
    # The expert's own actions on episode 0, replayed open loop on episode 0 (deterministic
    # physics) close the lid; on episodes 1.. the box sits elsewhere.
    actions = _expert_episode_actions(seed=7, index=0)
    result = blind_replay(
        actions, task="close_box", num_trials=1, num_envs=1, seed=7, progress=False
    )
    assert result["policy"] == "blind" and result["successes"] == 1
    assert result["mean_episode_length"] == len(actions)
    # a gripper held still never closes it; the buffer path averages its episodes
    still = actions[:1].expand(5, 9)

    class FakeBuffer:
        episodes = [0, 1]

        def episode(self, i):
            return TensorDict({"action": still + 0.0 * i}, [5])

    result = blind_replay(
        FakeBuffer(),
        task="close_box",
        num_trials=3,
        num_envs=2,
        seed=7,
        max_steps=10,
        progress=False,
    )
    assert RESULT_KEYS <= set(result)
    assert (result["trials"], result["successes"], result["mean_episode_length"]) == (3, 0, 10)


# --------------------------------------------------------------------------- tables
def _results():
    base = dict(task="close_box", level="L0", variant=None)
    rows = []
    for split, rates in (("iid", (0.9, 0.5, 0.8)), ("ood", (0.6, 0.3, 0.4))):
        for masking, rate in zip(("none", "rgb", "point_cloud"), rates, strict=True):
            rows.append(
                {
                    **base,
                    "split": split,
                    "masked": None if masking == "none" else masking,
                    "trials": 10,
                    "successes": round(rate * 10),
                    "success_rate": rate,
                }
            )
        rows.append(
            {
                **base,
                "split": split,
                "masked": None,
                "policy": "blind",
                "trials": 10,
                "successes": 1,
                "success_rate": 0.1,
            }
        )
    return rows


def test_results_table_has_a_row_per_split_and_masking_with_blind_beside():
    table = results_table(_results())
    lines = table.splitlines()
    assert len(lines) == 2 + 6
    assert "| close_box | L0 | ood | rgb | 0.30 | 3 / 10 | 0.10 (1/10) |" in lines
    assert all(line.endswith("0.10 (1/10) |") for line in lines[2:])


def test_plot_success_writes_a_png(tmp_path):
    path = plot_success(_results(), tmp_path / "plots" / "success.png")
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("module", ["batched_env", "rollout", "blind", "report", "suite", "row_store"])
def test_docstring_examples_run(module):
    import importlib

    mod = importlib.import_module(f"dipole_trl.evaluation.{module}")
    failed, attempted = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert attempted > 0 and failed == 0


def test_collector_loop_counts_the_lockstep_episodes():
    # loop="collector": TorchRL's Collector + MultiStepActorWrapper step the same episodes
    # (the oracle is deterministic, each episode gets its chunks at its own steps in both);
    # a finished sub-env resets at once there, so later queries hold sub-batches
    results, calls = {}, {}
    for loop in ("lockstep", "collector"):
        calls[loop] = []
        results[loop] = _evaluate_oracle(
            _make_oracle(calls=calls[loop]),
            env_kwargs={"end_on_success": True},
            seed=10_002,  # a stream whose episodes end at different steps
            loop=loop,
        )
    for k in ("trials", "successes", "mean_episode_length"):
        assert results["collector"][k] == results["lockstep"][k], k
    assert results["lockstep"]["successes"] >= 5
    assert set(calls["lockstep"]) == {3} and min(calls["collector"]) < 3
    with pytest.raises(ValueError, match="loop"):
        _evaluate_oracle(loop="gym")


def test_evaluate_checkpoint_names_a_masking_the_model_cannot_do(tmp_path):
    """--masked rgb on pc_dp3 used to end in a cleanup error that hid the real one."""
    import subprocess
    import sys
    from pathlib import Path

    from dipole_trl import make_policy
    from dipole_trl.checkpoint import save_checkpoint

    policy = make_policy("pc_dp3", action_dim=9, proprio_dim=9, image_size=32, num_points=64,
                         down_dims=(16, 32, 64), horizon=8, n_action_steps=4)  # fmt: skip
    ckpt = save_checkpoint(
        tmp_path / "pc.pt",
        {"policy": policy.config.to_dict(), "model": policy.state_dict(), "ema": None,
         "config": {"task": "close_box", "level": "L0", "seed": 42}},
    )  # fmt: skip
    recipe = Path(__file__).resolve().parents[1] / "recipes" / "evaluate_checkpoint.py"
    proc = subprocess.run(
        [sys.executable, str(recipe), str(ckpt), "--masked", "rgb", "--trials", "1"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "--masked rgb: masked: got 'rgb', the 'pc_dp3' model can mask" in proc.stderr
    assert "Traceback" not in proc.stderr
