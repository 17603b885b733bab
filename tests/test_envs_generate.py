"""Tests of the demonstration generator and the Gymnasium registration."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

import dipole_trl.envs
from dipole_trl.data import load_demonstrations
from dipole_trl.data.generate import generate
from dipole_trl.envs import GYM_IDS, LEVELS, SPLITS, TASKS, gym_id
from dipole_trl.keys import ACTION_KEY, POINT_CLOUD_KEY, POINT_COLOR_KEY, RGB_KEY

SMALL = dict(image_size=32, num_points=64, progress=False)


def _actions(root) -> list[torch.Tensor]:
    buffer = load_demonstrations(root, horizon=1)
    return [buffer.episode(i)[ACTION_KEY].clone() for i in range(buffer.num_episodes)]


def test_generator_resumes_without_duplicates(tmp_path):
    first = generate("close_box", "L1", 2, tmp_path / "a", **SMALL)
    assert first["episodes"] == 2 and first["successes"] == 2 and first["attempts"] == 2
    resumed = generate("close_box", "L1", 4, tmp_path / "a", **SMALL)
    assert resumed["resumed_at"] == 2 and resumed["episodes"] == 4 and resumed["attempts"] == 2
    again = generate("close_box", "L1", 4, tmp_path / "a", **SMALL)
    assert again["episodes"] == 4 and again["attempts"] == 0
    straight = generate("close_box", "L1", 4, tmp_path / "b", **SMALL)
    a, b = _actions(tmp_path / "a"), _actions(tmp_path / "b")
    assert len(a) == len(b) == 4
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not torch.equal(a[0][:5], a[1][:5])  # distinct episodes, not one repeated
    meta = json.loads((tmp_path / "a" / "metadata.json").read_text())
    assert [e["info"]["attempt"] for e in meta["episodes"]] == [0, 1, 2, 3]
    assert meta["info"]["task"] == "close_box" and meta["info"]["level"] == "L1"
    assert straight["successes"] == 4


def test_generator_interrupted_mid_run_resumes_to_the_same_dataset(tmp_path, monkeypatch):
    from dipole_trl.data import DemonstrationWriter

    original = DemonstrationWriter.add_episode

    def dying(self, episode, **kwargs):
        if self.num_episodes == 2:
            raise KeyboardInterrupt  # the process is stopped while writing episode 2
        return original(self, episode, **kwargs)

    monkeypatch.setattr(DemonstrationWriter, "add_episode", dying)
    with pytest.raises(KeyboardInterrupt):
        generate("stack_cube", "L0", 4, tmp_path / "cut", **SMALL)
    monkeypatch.setattr(DemonstrationWriter, "add_episode", original)
    assert load_demonstrations(tmp_path / "cut", horizon=1).num_episodes == 2
    resumed = generate("stack_cube", "L0", 4, tmp_path / "cut", **SMALL)
    assert resumed["resumed_at"] == 2 and resumed["episodes"] == 4
    generate("stack_cube", "L0", 4, tmp_path / "straight", **SMALL)
    cut, straight = _actions(tmp_path / "cut"), _actions(tmp_path / "straight")
    assert all(torch.equal(x, y) for x, y in zip(cut, straight, strict=True))


def test_generated_episodes_hold_every_observation(tmp_path):
    generate("stack_cube", "L2", 1, tmp_path, **SMALL)
    episode = load_demonstrations(tmp_path, horizon=1).episode(0)
    assert episode[RGB_KEY].shape[1:] == (3, 32, 32) and episode[RGB_KEY].dtype == torch.uint8
    assert episode[POINT_CLOUD_KEY].shape[1:] == (64, 3)
    colours = episode[POINT_COLOR_KEY]
    assert colours.shape[1:] == (64, 3) and colours.dtype == torch.float32
    assert 0.0 <= colours.min() and colours.max() <= 1.0 and colours.std() > 0.01
    assert episode[ACTION_KEY].shape[1:] == (9,)
    for key in (
        ("observation", "depth"),
        ("observation", "intrinsics"),
        ("observation", "extrinsics"),
    ):
        assert key in episode.keys(include_nested=True)


def test_two_workers_write_the_same_dataset_as_one(tmp_path):
    generate("close_box", "L0", 3, tmp_path / "one", **SMALL)
    generate("close_box", "L0", 3, tmp_path / "two", workers=2, **SMALL)
    one, two = _actions(tmp_path / "one"), _actions(tmp_path / "two")
    assert all(torch.equal(x, y) for x, y in zip(one, two, strict=True))


def test_command_prints_one_json_line(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "dipole_trl.data.generate",
            "--task",
            "close_box",
            "--level",
            "L0",
            "--episodes",
            "1",
            "--out",
            str(tmp_path),
            "--image-size",
            "32",
            "--num-points",
            "32",
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert {"task", "level", "episodes", "attempts", "successes"} <= set(summary)
    assert summary["episodes"] == 1 and summary["task"] == "close_box"


def test_command_rejects_an_unknown_task(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "dipole_trl.data.generate",
            "--task",
            "open_box",
            "--episodes",
            "1",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode != 0 and "close_box" in out.stderr


# ---------------------------------------------------------------------- gymnasium
def test_every_task_level_split_has_a_gym_id():
    assert len(GYM_IDS) == len(TASKS) * len(LEVELS) * len(SPLITS)
    assert gym_id("pick_soup", "L1", "ood") == "dipole_trl/PickSoup-L1-OOD-v5"
    assert all(i in gym.registry for i in GYM_IDS)
    assert dipole_trl.envs.register_envs() == GYM_IDS  # idempotent


def test_gym_env_reports_success_in_info():
    env = gym.make("dipole_trl/CloseBox-L0-IID-v2", image_size=32, num_points=32)
    obs, info = env.reset(seed=3)
    assert obs["rgb"].shape == (3, 32, 32) and obs["point_cloud"].shape == (32, 3)
    assert info["success"] is False
    assert env.observation_space.contains(obs)
    inner = env.unwrapped.env
    inner.expert, inner._expert = True, None
    from dipole_trl.envs.experts import WaypointExpert

    inner._expert = WaypointExpert(
        inner._expert_plan(), inner.data.mocap_pos[inner._mocap].copy(), inner.table_yaw, 0.05
    )
    for _ in range(inner.MAX_STEPS):
        obs, reward, terminated, truncated, info = env.step(inner.expert_action())
        if terminated or truncated:
            break
    assert info["success"] is True and terminated and reward == 1.0
    env.close()


def test_gym_seed_reproduces_the_first_frame():
    a = gym.make("dipole_trl/StackCube-L2-OOD-v3", image_size=32, num_points=0)
    b = gym.make("dipole_trl/StackCube-L2-OOD-v3", image_size=32, num_points=0)
    assert np.array_equal(a.reset(seed=9)[0]["rgb"], b.reset(seed=9)[0]["rgb"])
    assert "point_cloud" not in a.reset(seed=9)[0]


@pytest.mark.parametrize("bad", ["dipole_trl/CloseBox-L3-IID-v2"])
def test_unknown_gym_id_fails(bad):
    with pytest.raises(gym.error.Error):
        gym.make(bad)


# ---------------------------------------------------------------------- benchmark table
def test_benchmark_command_rewrites_its_section(tmp_path, capsys):
    from dipole_trl.evaluation.benchmark_table import BEGIN, END, main

    doc = tmp_path / "bench.md"
    doc.write_text(f"# title\n\n{BEGIN}\nold\n{END}\n\nfooter\n")
    main(
        [
            "--episodes",
            "2",
            "--tasks",
            "close_box",
            "--levels",
            "L0",
            "--no-variants",
            "--out",
            str(doc),
        ]
    )
    text = doc.read_text()
    assert text.startswith("# title") and text.rstrip().endswith("footer") and "old" not in text
    assert "| close_box | L0 | 1.00 | 1.00 |" in text
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    expert = [r for r in summary["rows"] if r["policy"] == "expert"]
    assert [r["split"] for r in expert] == ["iid", "ood"] and expert[0]["success_rate"] == 1.0
