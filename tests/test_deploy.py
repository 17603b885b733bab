"""PolicyRunner: the training pipeline from raw frames, three chunk transitions, latency."""

import collections
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torch import nn

pytest.importorskip("cv2")

from dipole_trl import make_policy  # noqa: E402
from dipole_trl.checkpoint import save_checkpoint  # noqa: E402
from dipole_trl.deploy import PolicyRunner, policy_layout, run_benchmark_episodes  # noqa: E402
from dipole_trl.envs import make_env, task_class  # noqa: E402
from dipole_trl.evaluation import evaluate  # noqa: E402
from dipole_trl.keys import (  # noqa: E402
    ACTION_CHUNK_KEY,
    ACTION_PRED_KEY,
    POINT_CLOUD_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(image_size=32, num_points=64, down_dims=(16, 32, 64), n_obs_steps=2, horizon=8,
             n_action_steps=4, sampler="ddim", num_inference_steps=2)  # fmt: skip


class _Clock(nn.Module):
    """A stand-in policy that reads the time from the proprio and writes it into its chunk.

    ``proprio = [t]`` at step ``t``; the chunk's action ``j`` is
    ``[time the chunk was computed at, t - (To - 1) + j]``: a runner that executes the
    right action at the right step returns ``action[1] == t``.
    """

    def __init__(self, n_obs_steps=2, horizon=12, n_action_steps=4, delay=0.0):
        super().__init__()
        self.n_obs_steps, self.horizon, self.n_action_steps = n_obs_steps, horizon, n_action_steps
        self.image_size, self.num_points, self.proprio_dim, self.action_dim = 8, 8, 1, 2
        self.obs_encoder = nn.Module()
        self.obs_encoder.uses_rgb = self.obs_encoder.uses_points = False
        self.delay = delay
        self.calls = 0
        self.in_keys, self.out_keys = [PROPRIO_KEY], [ACTION_PRED_KEY, ACTION_CHUNK_KEY]

    def forward(self, td):
        self.calls += 1
        if self.delay:
            time.sleep(self.delay)
        now = td.get(PROPRIO_KEY)[:, -1, 0]
        j = torch.arange(self.horizon, dtype=torch.float32)
        pred = torch.stack(
            [now[:, None].expand(-1, self.horizon), now[:, None] - (self.n_obs_steps - 1) + j], -1
        )
        td.set(ACTION_PRED_KEY, pred)
        return td


def _drive(runner, steps, period=0.0):
    out = []
    for t in range(steps):
        out.append(runner.act({"proprio": torch.tensor([float(t)])}))
        if period:
            time.sleep(period)
    return torch.stack(out)


def test_plain_mode_executes_chunks_at_the_right_steps():
    policy = _Clock()
    actions = _drive(PolicyRunner(policy), 13)
    assert torch.equal(actions[:, 1], torch.arange(13.0))  # the action meant for each step
    assert torch.equal(actions[:, 0], torch.arange(13.0) // 4 * 4)  # re-planned every Ta steps
    assert policy.calls == 4


def test_history_is_padded_with_the_first_frame_after_reset():
    seen = []
    policy = _Clock(n_obs_steps=3)
    real = policy.forward
    policy.forward = lambda td: (seen.append(td.get(PROPRIO_KEY)[0, :, 0].tolist()), real(td))[1]
    runner = PolicyRunner(policy)
    _drive(runner, 5)
    runner.reset()
    runner.act({"proprio": torch.tensor([7.0])})
    assert seen == [[0.0, 0.0, 0.0], [2.0, 3.0, 4.0], [7.0, 7.0, 7.0]]


def test_temporal_ensembling_averages_overlapping_chunks_with_act_weights():
    decay = 0.5
    policy = _Clock(n_obs_steps=2, horizon=8)
    runner = PolicyRunner(policy, mode="ensemble", ensemble_decay=decay)
    actions = _drive(runner, 12)
    assert torch.allclose(actions[:, 1], torch.arange(12.0))  # every chunk agrees on the time
    span = 8 - 2 + 1  # actions of a chunk from its current step on
    for t in range(12):
        starts = torch.arange(max(0, t - span + 1), t + 1, dtype=torch.float32)  # oldest first
        w = torch.exp(-decay * torch.arange(len(starts), dtype=torch.float32))
        assert torch.isclose(actions[t, 0], (w * starts).sum() / w.sum(), atol=1e-5)
    assert policy.calls == 12  # one chunk per step
    assert not torch.equal(actions[:, 0], torch.arange(12.0))  # the older chunks do count


def test_async_replanning_denoises_while_executing_and_stays_aligned():
    delay, period, margin = 0.05, 0.03, 3
    policy = _Clock(n_obs_steps=2, horizon=12, n_action_steps=4, delay=delay)
    with PolicyRunner(policy, mode="async", replan_margin=margin) as runner:
        actions = _drive(runner, 14, period=period)
        report = runner.latency()
        calls = list(runner._calls)
    assert torch.equal(actions[:, 1], torch.arange(14.0))  # skipped the steps since launch
    # each later chunk was computed from the observation margin + 1 .. margin + Ta steps back
    lag = actions[4:, 0] - torch.arange(4, 14.0)
    assert ((-lag >= margin + 1) & (-lag <= margin + 4)).all()
    assert report["stalls"] == 0 and report["inference_calls"] >= 3
    assert calls[0] >= delay  # the first chunk of an episode is computed in the call
    assert max(calls[1:]) < delay / 2  # the others never waited for an inference
    # without time to finish (no period between calls) it stalls, still aligned
    with PolicyRunner(_Clock(horizon=12, delay=0.02), mode="async", replan_margin=2) as runner:
        actions = _drive(runner, 12)
        assert runner.latency()["stalls"] > 0
    assert torch.equal(actions[:, 1], torch.arange(12.0))
    with pytest.raises(ValueError, match="replan_margin: got 4, expected 1..3"):
        PolicyRunner(_Clock(horizon=12), mode="async", replan_margin=4)


def test_plain_mode_matches_the_policy_on_the_same_history():
    """From the env's raw frames the runner rebuilds the env's point clouds exactly, pads the
    history like the evaluation env, and returns the policy's own chunk."""
    seed = 3
    env = make_env("close_box", image_size=32, num_points=64, seed=seed)
    policy = make_policy("dipole", action_dim=9, proprio_dim=9, **SMALL).eval()
    runner = PolicyRunner(policy, workspace=task_class("close_box").WORKSPACE, seed=seed)
    history = collections.deque(maxlen=2)
    td = env.reset()
    expected = []
    for t in range(10):
        frame = {k: td.get(("observation", k)) for k in ("rgb", "point_cloud", "proprio")}
        history.extend([frame] * (2 if t == 0 else 1))
        if t % 4 == 0:
            torch.manual_seed(100 + t)
        action = runner.act(td)  # reads rgb, depth, intrinsics, extrinsics, proprio
        assert torch.equal(runner.executor.history[POINT_CLOUD_KEY][0, -1], frame["point_cloud"])
        if t % 4 == 0:
            obs = TensorDict(
                {
                    RGB_KEY: torch.stack([f["rgb"] for f in history])[None],
                    POINT_CLOUD_KEY: torch.stack([f["point_cloud"] for f in history])[None],
                    PROPRIO_KEY: torch.stack([f["proprio"] for f in history])[None],
                },
                [1],
            )
            torch.manual_seed(100 + t)
            expected = list(policy(obs).get(ACTION_CHUNK_KEY)[0])
        assert torch.equal(action, expected.pop(0))
        td = env.step(td.set("action", action))["next"]
    env.close()


def test_observations_are_refused_by_name():
    policy = make_policy("dipole", action_dim=9, proprio_dim=9, **SMALL)
    runner = PolicyRunner(policy, seed=0)
    K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 15.5], [0, 0, 1]])
    E = torch.eye(4)
    E[2, 3] = 1.0
    good = {"rgb": torch.zeros(3, 32, 32, dtype=torch.uint8), "depth": torch.ones(32, 32),
            "intrinsics": K, "extrinsics": E, "proprio": torch.zeros(9)}  # fmt: skip
    assert runner.act(good).shape == (9,)
    cases = [
        ({"proprio": None}, KeyError, "missing 'proprio'"),
        ({"proprio": torch.zeros(7)}, ValueError, r"'proprio': got torch.float32 \[7\], expected float \[9\]"),
        ({"rgb": torch.zeros(3, 32, 32)}, ValueError, r"'rgb': got float32 \[3, 32, 32\], expected uint8"),
        ({"rgb": None}, KeyError, "missing 'rgb'"),
        ({"depth": None}, KeyError, r"missing \['depth'\]"),
        ({"intrinsics": torch.eye(4)}, ValueError, r"'intrinsics': got \[4, 4\], expected \[3, 3\]"),
        ({"depth": torch.ones(16, 16)}, ValueError, r"depth: got \[16, 16\] pixels, its image has \[32, 32\]"),
        ({"depth": None, "point_cloud": torch.zeros(32, 3)}, ValueError, r"'point_cloud': got torch.float32 \[32, 3\], expected float \[64, 3\]"),
    ]  # fmt: skip
    for change, error, message in cases:
        obs = {k: v for k, v in {**good, **change}.items() if v is not None}
        with pytest.raises(error, match=message):
            runner.act(obs)
    # an env TensorDict's nested keys are read as well
    nested = TensorDict({("observation", k): v for k, v in good.items()}, [])
    assert runner.act(nested).shape == (9,)
    with pytest.raises(ValueError, match="mode: got 'smooth'"):
        PolicyRunner(policy, mode="smooth")


def test_from_checkpoint_takes_the_task_workspace_and_reports_latency(tmp_path):
    policy = make_policy("pc_dp3", action_dim=9, proprio_dim=9, **SMALL)
    path = save_checkpoint(
        tmp_path / "ckpt.pt",
        {
            "policy": policy.config.to_dict(),
            "model": policy.state_dict(),
            "ema": None,
            "config": {"task": "close_box"},
        },
    )
    runner = PolicyRunner.from_checkpoint(path, device="cpu", control_period_s=1e-6)
    assert runner.camera.workspace == [list(b) for b in task_class("close_box").WORKSPACE]
    assert policy_layout(runner.policy) == {"n_obs_steps": 2, "horizon": 8, "n_action_steps": 4,
                                            "image_size": 32, "num_points": 64,
                                            "proprio_dim": 9, "action_dim": 9}  # fmt: skip
    env = make_env("close_box", image_size=32, num_points=64, seed=0)
    td = env.reset()
    runner.warmup()
    for _ in range(6):
        td = env.step(td.set("action", runner.act(td)))["next"]
    env.close()
    report = runner.latency()
    assert report["calls"] == 6 and report["inference_calls"] == 2  # the warm-up is not counted
    assert report["p50_ms"] <= report["p95_ms"] <= report["max_ms"]
    assert report["overruns"] == 6 and report["mode"] == "plain"


def test_from_checkpoint_takes_an_imported_datasets_camera_options(tmp_path):
    from dipole_trl.data import DemonstrationWriter

    info = {"workspace": [[-1.0, -1.0, 0.0], [1.0, 1.0, 0.5]], "convention": "opencv",
            "hole_filling": "median", "distortion": [[-0.1, 0.01, 0.0, 0.0, 0.0]]}  # fmt: skip
    with DemonstrationWriter(tmp_path / "data", metadata=info) as writer:
        writer.add_episode(TensorDict({"action": torch.zeros(3, 9)}, [3]))
    policy = make_policy("pc_dp3", action_dim=9, proprio_dim=9, **SMALL)
    path = save_checkpoint(
        tmp_path / "ckpt.pt",
        {
            "policy": policy.config.to_dict(),
            "model": policy.state_dict(),
            "extra": {"dataset": str(tmp_path / "data")},
        },
    )
    camera = PolicyRunner.from_checkpoint(path).camera
    assert camera.workspace == info["workspace"] and camera.convention == "opencv"
    assert camera.hole_filling == "median" and camera.distortion == info["distortion"]
    assert PolicyRunner.from_checkpoint(path, hole_filling="mask").camera.hole_filling == "mask"


@pytest.mark.parametrize("name", ["dipole", "pc_dp3", "rgbd_resnet18"])
def test_runner_from_raw_frames_is_in_lock_step_with_the_collector_evaluation(name):
    """The same policy, the same episodes: every policy call of the runner gets the same
    input as the collector's (bit for bit), so both count the same successes."""
    seed, steps = 7, 12
    policy = make_policy(name, action_dim=9, proprio_dim=9, **SMALL).eval()
    calls = []
    forward = policy.forward
    policy.forward = lambda td: (calls.append(td.clone()), forward(td))[1]
    # the TorchRL Collector loop, episodes played to the time limit: the runner's protocol
    result = evaluate(policy, task="close_box", num_trials=2, num_envs=1, seed=seed,
                      max_steps=steps, progress=False, loop="collector",
                      env_kwargs={"end_on_success": False})  # fmt: skip
    collector, calls[:] = calls[1:], []  # [0]: the collector's probing call
    runner = PolicyRunner(policy, workspace=task_class("close_box").WORKSPACE, seed=seed)
    mine = run_benchmark_episodes(runner, task="close_box", episodes=2, seed=seed, max_steps=steps)
    ours = calls[1:]  # [0]: the warm-up
    assert len(ours) == len(collector) == 2 * steps // 4
    for a, b in zip(collector, ours):
        # the collector hands the policy the env's whole TensorDict: compare what it reads
        assert set(b.keys(True, True)) == set(policy.in_keys) <= set(a.keys(True, True))
        for key in b.keys(True, True):
            assert torch.equal(a.get(key), b.get(key)), key
    assert mine["successes"] == result["successes"]
    assert mine["mean_episode_length"] == result["mean_episode_length"] == steps


@pytest.mark.slow
def test_example_reaches_the_collectors_success_episode_for_episode(tmp_path):
    """A smoke-trained checkpoint through the runner and through the collector (2 episodes)."""
    out = tmp_path / "run"
    train = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "offline_dipole.py"), "--preset", "smoke",
         "--model", "pc_dp3", "--out", str(out), "--data-dir", str(tmp_path / "data"), "--skip-eval"],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert train.returncode == 0, train.stderr[-2000:]
    run = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "deploy_runner.py"), str(out / "checkpoint.pt"),
         "--episodes", "2"], capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    import json

    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["runner"]["successes"] == report["collector"]["successes"]
    assert report["runner"]["mean_episode_length"] == report["collector"]["mean_episode_length"]


def _good_frame():
    K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 15.5], [0, 0, 1]])
    E = torch.eye(4)
    E[2, 3] = 1.0
    return {"rgb": torch.zeros(3, 32, 32, dtype=torch.uint8), "depth": torch.ones(32, 32),
            "intrinsics": K, "extrinsics": E, "proprio": torch.zeros(9)}  # fmt: skip


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_proprio_is_refused_by_name_and_no_action_comes_out(value):
    runner = PolicyRunner(make_policy("dipole", action_dim=9, proprio_dim=9, **SMALL), seed=0)
    obs = _good_frame()
    obs["proprio"][4] = value
    with pytest.raises(ValueError, match=r"'proprio': 1 of 9 values are not finite \(index \[4\]"):
        runner.act(obs)
    obs = {**_good_frame(), "depth": None, "point_cloud": torch.zeros(64, 3)}
    obs["point_cloud"][3, 1] = value
    del obs["depth"]
    with pytest.raises(ValueError, match=r"'point_cloud': 1 of 64 points are not finite"):
        runner.act(obs)


def test_a_policy_with_nan_weights_never_returns_an_action():
    policy = make_policy("dipole", action_dim=9, proprio_dim=9, **SMALL)
    with torch.no_grad():
        for p in policy.parameters():
            p.fill_(float("nan"))
    runner = PolicyRunner(policy, seed=0)
    with pytest.raises(FloatingPointError, match="non-finite action chunk"):
        runner.act(_good_frame())


def test_a_depth_dropout_warns_once_with_the_count_of_valid_pixels(caplog):
    runner = PolicyRunner(make_policy("dipole", action_dim=9, proprio_dim=9, **SMALL), seed=0)
    dropout = {**_good_frame(), "depth": torch.full((32, 32), float("nan"))}
    with caplog.at_level("WARNING", logger="dipole_trl.deploy.observation"):
        runner.act(_good_frame())
        for _ in range(3):
            assert torch.isfinite(runner.act(dropout)).all()
        runner.act(_good_frame())
        runner.act({**dropout, "depth": torch.zeros(32, 32)})  # a second dropout
    warnings = [r.getMessage() for r in caplog.records if "valid pixels" in r.getMessage()]
    assert len(warnings) == 2, warnings
    assert "depth frame at step 1 has 0 valid pixels of 1024" in warnings[0]
    assert runner.empty_frames == 4


@pytest.mark.parametrize("module", ["runner", "observation"])
def test_docstring_examples_run(module):
    import doctest
    import importlib

    mod = importlib.import_module(f"dipole_trl.deploy.{module}")
    failed, attempted = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert attempted > 0 and failed == 0
