"""Tests of dipole_trl.diagnostics: each command answers its question on cases whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from dipole_trl import keys
from dipole_trl.diagnostics import chunks, cue_swap, dart_expert, metaworld_experts

TA, N = 4, 32  # executed steps per chunk, points per cloud


def _episode(shift: float, length: int = 12) -> TensorDict:
    """A fake demonstration: the hand moves along x from ``shift``, the scene sits at
    ``-shift`` below 0.88 m, the gripper's points above it, at the hand."""
    t = torch.arange(length, dtype=torch.float32)
    hand = torch.stack([shift + 0.01 * t, torch.zeros(length), torch.full((length,), 1.0)], -1)
    scene = torch.tensor([-shift, 0.0, 0.8]).expand(length, N // 2, 3)
    gripper = hand[:, None, :].expand(length, N // 2, 3)
    return TensorDict(
        {
            keys.PROPRIO_KEY: torch.cat([hand, torch.zeros(length, 6)], -1),
            keys.POINT_CLOUD_KEY: torch.cat([scene, gripper], 1),
            keys.ACTION_KEY: torch.cat([hand + 0.01, torch.zeros(length, 6)], -1),
        },
        batch_size=[length],
    )


class _Buffer:
    def __init__(self, episodes):
        self.episodes = episodes

    def episode(self, e):
        return self.episodes[e]


class _Policy(torch.nn.Module):
    """Outputs, for every chunk step, the mean of the points it is told to read (or the hand)."""

    n_obs_steps, n_action_steps = 1, TA
    in_keys = [keys.POINT_CLOUD_KEY, keys.PROPRIO_KEY]

    def __init__(self, reads: str):
        super().__init__()
        self.reads = reads

    def forward(self, td):
        cloud, hand = td[keys.POINT_CLOUD_KEY][:, -1], td[keys.PROPRIO_KEY][:, -1, :3]
        z = cloud[..., 2:3]
        target = {
            "proprio": hand,
            "scene": (cloud * (z <= 0.88)).sum(1) / (z <= 0.88).sum(1),
            "gripper": (cloud * (z > 0.88)).sum(1) / (z > 0.88).sum(1),
        }[self.reads]
        return TensorDict({keys.ACTION_CHUNK_KEY: target[:, None].expand(-1, TA, 3)}, [1])


def test_merge_clouds_takes_each_side_from_its_cloud():
    merge = cue_swap.merge_clouds
    low = torch.tensor([[0.0, 0.0, 0.8], [1.0, 0.0, 0.9], [2.0, 0.0, 0.7]])
    high = torch.tensor([[5.0, 0.0, 0.8], [6.0, 0.0, 1.0], [7.0, 0.0, 1.1]])
    out = merge(low, high, 0.88)
    assert out.shape == (3, 3)
    # low's points at or below the height (x 0, 2), high's above it (x 6, 7): no other
    assert set(out[:, 0].tolist()) <= {0.0, 2.0, 6.0, 7.0} and len(set(out[:, 0].tolist())) == 3
    assert torch.equal(merge(low, high, 0.88), out)  # a seeded draw


def test_each_cue_moves_only_the_policy_that_reads_it():
    rows_of = cue_swap.swap_rows
    buffer = _Buffer([_episode(0.0), _episode(0.3), _episode(0.1), _episode(-0.2)])
    for reads, moved in (
        ("proprio", {"proprio", "proprio position"}),  # the fake policy reads the position
        ("scene", {"cloud", "cloud objects"}),
        ("gripper", {"cloud", "cloud gripper"}),
    ):
        rows = rows_of(_Policy(reads), buffer, step=2, pairs=2, height=0.88)
        assert list(rows) == [
            "none",
            "proprio",
            "proprio position",
            "proprio orientation",
            "proprio fingers",
            "cloud",
            "cloud objects",
            "cloud gripper",
        ]
        for cue, dists in rows.items():
            assert len(dists) == 2
            if cue in moved:
                assert dists != rows["none"], (reads, cue)
            else:
                assert dists == rows["none"], (reads, cue)
    # a policy reading the hand lands on demonstration b's path when b's hand is given
    proprio = rows_of(_Policy("proprio"), buffer, step=2, pairs=2, height=0.88)
    assert all(b < a for a, b in proprio["proprio"]) and all(a < b for a, b in proprio["none"])


# ------------------------------------------------------------------ chunks
def test_chunk_errors_measure_how_far_the_chunk_lands_from_the_demonstration():
    buffer = _Buffer([_episode(0.0), _episode(0.3), _episode(0.1), _episode(-0.2)])
    # the fake policy repeats its hand + 1 cm (the demonstrated action of the window's first
    # step) over the chunk, while the demonstration moves 1 cm a step: misses 0, 1, 2, 3 cm
    policy = _Policy("proprio")
    policy.forward = lambda td: TensorDict(
        {keys.ACTION_CHUNK_KEY: (td[keys.PROPRIO_KEY][:, -1, :3] + 0.01)[:, None].expand(-1, TA, 3)},
        [1],
    )
    errors = chunks.chunk_errors(policy, buffer, episodes=4, starts=(1, 9))
    assert list(errors) == [1, 9]
    assert errors[1] == pytest.approx([0.015, 0.015], abs=1e-6)  # episodes 0 and 2
    assert errors[9] == []  # 9 + Ta steps overrun a 12-step demonstration


def test_every_diagnostic_is_a_command_with_usage(capsys):
    from dipole_trl.diagnostics import trace_rollouts

    for module in (chunks, cue_swap, trace_rollouts, dart_expert, metaworld_experts):
        name = module.__name__.rsplit(".", 1)[1]
        with pytest.raises(SystemExit) as done:
            module.main(["--help"])
        assert done.value.code == 0
        said = capsys.readouterr().out
        assert f"usage: python -m dipole_trl.diagnostics.{name}" in said
        assert module.__doc__.splitlines()[0] in " ".join(said.split())


# ------------------------------------------------------------------ experts
def test_the_dart_expert_without_noise_is_the_expert():
    done = dart_expert.approach_steps("close_box", "L0", layouts=2, seed=42)
    assert done.shape == (2, 2) and (done[:, 0] < done[:, 1]).all()  # waypoint 0, then 1
    ok, length = dart_expert.successes("close_box", "L0", 0.0, 0, layouts=2, seed=42)
    assert ok == 2 and length > done[:, 1].mean()  # the approach, then the closing push
    # a noise of metres throws the hand off the lid: no success
    assert dart_expert.successes("close_box", "L0", 5.0, 0, layouts=1, seed=42)[0] == 0


def test_blind_replay_pads_each_demonstration_with_its_last_action():
    demos = [np.array([[0.0] * 4, [2.0] * 4]), np.array([[2.0] * 4, [4.0] * 4, [6.0] * 4])]
    mean = metaworld_experts.mean_demonstration(demos)
    assert mean.shape == (3, 4) and mean[:, 0].tolist() == [1.0, 3.0, 4.0]


def test_the_metaworld_expert_succeeds_and_its_replay_repeats():
    pytest.importorskip("metaworld")  # the optional extra
    expert = metaworld_experts.play("metaworld/box-close", "L0", "iid", 1, seed=0)
    ((success, actions),) = expert
    assert success and actions.shape[1] == 4
    # the same episode replayed open loop from its own actions succeeds again
    ((again, replayed),) = metaworld_experts.play(
        "metaworld/box-close", "L0", "iid", 1, seed=0, actions=actions
    )
    assert again and len(replayed) == len(actions)


# ------------------------------------------------------------------ trace_rollouts
def test_a_demonstration_replayed_in_its_own_layout_succeeds_where_it_did(tmp_path):
    from dipole_trl.checkpoint import build_policy
    from dipole_trl.data import DemonstrationBuffer, read_metadata
    from dipole_trl.data.demos import ensure_demonstrations
    from dipole_trl.diagnostics import trace_rollouts
    from dipole_trl.configs.run import preset_config

    data = ensure_demonstrations(
        tmp_path, "close_box", "L0", 2, image_size=32, num_points=64, seed=42, progress=False
    )
    buffer = DemonstrationBuffer(data, horizon=1)
    policy = build_policy(preset_config("smoke").policy.replace(action_dim=9, proprio_dim=9))
    policy.set_normalization(buffer.normalizer_stats())
    max_steps = read_metadata(data)["info"]["max_steps"]
    for e in range(2):
        demo = buffer.episode(e)
        # the demonstration's own actions from the replayed reset: the recorded episode again
        r = trace_rollouts.rollout(
            policy, trace_rollouts.replay_env(data, e), demo, max_steps=max_steps,
            demo_steps=len(demo),
        )  # fmt: skip
        assert r["success_step"] == len(demo), (e, r["success_step"], len(demo))
        assert r["gap_cm"] < 0.1 and 0.0 <= r["pinned"] <= 1.0
        assert len(r["path"]) == len(demo) and len(r["demo_path"]) == len(demo) - 1
