"""DART demonstrations: perturbed execution, the expert's corrections as labels."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from dipole_trl.data import load_demonstrations
from dipole_trl.data.dart import NOISY_DIMS, DartExpertPolicy
from dipole_trl.data.demos import dataset_dir
from dipole_trl.data.generate import generate
from dipole_trl.envs.core import episode_seed_of
from dipole_trl.envs.experts import Waypoint, WaypointExpert
from dipole_trl.envs.make import task_class
from dipole_trl.keys import ACTION_KEY, PROPRIO_KEY

SMALL = dict(image_size=32, num_points=64, progress=False)


def test_expert_continues_from_a_perturbed_command():
    goal = np.array([0.5, 0.0, 0.3])
    expert = WaypointExpert([Waypoint(goal, 0.0, 0.04, speed=0.02)], [0.3, 0.0, 0.3], 0.0, 0.04)
    first = expert.act(np.array([0.3, 0.0, 0.3]), np.array([0.3, 0.0, 0.3]))
    assert np.allclose(first[:3], [0.32, 0.0, 0.3], atol=1e-6) and expert.corrections == 0
    pushed = np.array([0.32, 0.05, 0.3])  # the executed command, 5 cm off the plan
    second = expert.act(pushed, pushed)
    step = second[:3] - pushed
    heading = (goal - pushed) / np.linalg.norm(goal - pushed)
    assert expert.corrections == 1
    assert np.isclose(np.linalg.norm(step), 0.02, atol=1e-6)  # the waypoint's speed
    assert np.allclose(step / np.linalg.norm(step), heading, atol=1e-5)  # back to the goal


@pytest.mark.parametrize("task", ["pick_soup", "close_box"])
def test_clean_execution_never_corrects(task):
    cls = task_class(task)
    sim = cls("L1", render=False, expert=True)
    sim.EXPERT_FOLLOWS_EXECUTION = True  # as in DART data: it would correct any deviation
    sim.reset(episode_seed=episode_seed_of(42, 0))
    solved = False
    for _ in range(cls.MAX_STEPS):
        if solved := sim.step(sim.expert_action()):
            break
    assert solved and sim._expert.corrections == 0


def test_dart_policy_noise_has_its_scale_and_ignores_the_batch_layout():
    n = 2000
    td = TensorDict(
        {
            "expert_action": torch.zeros(n, 9),
            "episode_index": torch.arange(n).unsqueeze(-1),
            "step_count": torch.full((n, 1), 3),
        },
        batch_size=[n],
    )
    noisy = DartExpertPolicy(0.01, seed=42)(td.clone())[ACTION_KEY]
    assert noisy[:, NOISY_DIMS:].abs().max() == 0  # orientation and fingers untouched
    assert abs(float(noisy[:, :NOISY_DIMS].std()) - 0.01) < 0.001
    assert abs(float(noisy[:, :NOISY_DIMS].mean())) < 0.001
    one = DartExpertPolicy(0.01, seed=42)(td[7].clone())[ACTION_KEY]
    assert torch.equal(one, noisy[7])
    other_seed = DartExpertPolicy(0.01, seed=43)(td[7].clone())[ACTION_KEY]
    assert not torch.equal(other_seed, one)
    with pytest.raises(ValueError, match="dart noise: got -0.1"):
        DartExpertPolicy(-0.1, seed=0)


def test_dart_steps_perturb_the_first_steps_of_each_episode_only():
    steps = torch.arange(40).repeat(5)  # five episodes of 40 steps
    td = TensorDict(
        {
            "expert_action": torch.zeros(200, 9),
            "episode_index": torch.arange(5).repeat_interleave(40).unsqueeze(-1),
            "step_count": steps.unsqueeze(-1),
        },
        batch_size=[200],
    )
    every = DartExpertPolicy(0.01, seed=42)(td.clone())[ACTION_KEY]
    first = DartExpertPolicy(0.01, seed=42, steps=16)(td.clone())[ACTION_KEY]
    early = steps < 16
    assert torch.equal(first[early], every[early])  # the same draws where it perturbs
    assert (first[early, :NOISY_DIMS] != 0).all()
    assert (first[~early] == 0).all()  # from step 16 on, the expert's own action
    for bad in (-1, 2.5):
        with pytest.raises(ValueError, match=f"dart steps: got {bad!r}"):
            DartExpertPolicy(0.01, seed=0, steps=bad)


def test_dart_demonstrations_store_the_experts_corrections(tmp_path):
    sigma, seed = 0.01, 0
    summary = generate("close_box", "L0", 2, tmp_path / "dart", dart_noise=sigma, **SMALL)
    generate("close_box", "L0", 2, tmp_path / "clean", **SMALL)
    assert summary["episodes"] == 2
    meta = json.loads((tmp_path / "dart" / "metadata.json").read_text())
    assert meta["info"]["dart_noise"] == sigma
    dart = load_demonstrations(tmp_path / "dart", horizon=1)
    clean = load_demonstrations(tmp_path / "clean", horizon=1)
    for index in range(2):
        attempt = meta["episodes"][index]["info"]["attempt"]
        stored = dart.episode(index)
        # the same layout, played again by hand: the label is the expert's action at each
        # visited state, and the executed command is the label plus that step's noise
        cls = task_class("close_box")
        sim = cls("L0", render=False, expert=True)
        sim.EXPERT_FOLLOWS_EXECUTION = True
        sim.reset(episode_seed=episode_seed_of(seed, attempt))
        labels, off_plan = [], []
        for t in range(stored.shape[0]):
            label = sim.expert_action().astype(np.float32)
            noise = np.random.default_rng([seed, attempt, t]).normal(0.0, sigma, NOISY_DIMS)
            executed = label.copy()
            executed[:NOISY_DIMS] += noise.astype(np.float32)
            labels.append(label)
            sim.step(executed)
            off_plan.append(np.linalg.norm(executed[:3] - label[:3]))
        assert np.allclose(np.stack(labels), stored[ACTION_KEY].numpy(), atol=1e-4)
        assert sim._expert.corrections > stored.shape[0] // 2  # it corrected most steps
        # and the visited states left the clean demonstration's path
        path = stored[PROPRIO_KEY][:, :3]
        clean_path = clean.episode(index)[PROPRIO_KEY][: path.shape[0], :3]
        assert float((path[: clean_path.shape[0]] - clean_path).norm(dim=-1).max()) > 0.01


def test_dart_demonstrations_are_their_own_dataset(tmp_path):
    layout = dict(image_size=96, num_points=512, seed=42)
    clean = dataset_dir(tmp_path, "pick_soup", "L0", **layout)
    dart = dataset_dir(tmp_path, "pick_soup", "L0", dart_noise=0.005, **layout)
    assert clean.name == "pick_soup-L0-96px-512pts-seed42-v4"
    assert dart.name == "pick_soup-L0-96px-512pts-seed42-v4-dart5mm"
    generate("close_box", "L0", 1, tmp_path / "d", **SMALL)
    with pytest.raises(ValueError, match="'dart_noise': stored 0.0, given 0.005"):
        generate("close_box", "L0", 2, tmp_path / "d", dart_noise=0.005, **SMALL)
    with pytest.raises(ValueError, match="dart_noise: got -1"):
        generate("close_box", "L0", 2, tmp_path / "e", dart_noise=-1.0, **SMALL)
    shuffled = dataset_dir(tmp_path, "pick_soup", "L0", variant="shuffled", **layout)
    assert shuffled.name == "pick_soup-L0-shuffled-96px-512pts-seed42-v4"
    first = dataset_dir(tmp_path, "pick_soup", "L0", dart_noise=0.01, dart_steps=16, **layout)
    assert first.name == "pick_soup-L0-96px-512pts-seed42-v4-dart10mm-first16"
    with pytest.raises(ValueError, match="dart_steps: got 16 with dart_noise 0"):
        generate("close_box", "L0", 2, tmp_path / "f", dart_steps=16, **SMALL)
    with pytest.raises(ValueError, match="dart_steps: got -2"):
        generate("close_box", "L0", 2, tmp_path / "f", dart_noise=0.01, dart_steps=-2, **SMALL)
