"""Tests of bench/cue_swap.py: each swapped cue reaches the policy from the other demonstration."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch
from tensordict import TensorDict

from dipole_trl import keys

ROOT = Path(__file__).resolve().parents[1]
TA, N = 4, 32  # executed steps per chunk, points per cloud


def _cue_swap():
    spec = importlib.util.spec_from_file_location("cue_swap", ROOT / "bench" / "cue_swap.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
    merge = _cue_swap().merge_clouds
    low = torch.tensor([[0.0, 0.0, 0.8], [1.0, 0.0, 0.9], [2.0, 0.0, 0.7]])
    high = torch.tensor([[5.0, 0.0, 0.8], [6.0, 0.0, 1.0], [7.0, 0.0, 1.1]])
    out = merge(low, high, 0.88)
    assert out.shape == (3, 3)
    # low's points at or below the height (x 0, 2), high's above it (x 6, 7): no other
    assert set(out[:, 0].tolist()) <= {0.0, 2.0, 6.0, 7.0} and len(set(out[:, 0].tolist())) == 3
    assert torch.equal(merge(low, high, 0.88), out)  # a seeded draw


def test_each_cue_moves_only_the_policy_that_reads_it():
    rows_of = _cue_swap().swap_rows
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
