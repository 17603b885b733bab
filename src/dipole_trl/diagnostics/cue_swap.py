"""Which input steers a trained policy: its chunk when one cue comes from another demonstration.

Usage::

    python -m dipole_trl.diagnostics.cue_swap runs/pick/checkpoint.pt data/pick_soup-L0-96px-512pts-seed42-v3
    python -m dipole_trl.diagnostics.cue_swap CKPT DATA --steps 0 4 --pairs 8 --split-height 0.88

For pairs of demonstrations ``(a, b)`` (episodes 0 and 1, 2 and 3, ...) at step ``t``, the
policy sees ``a``'s observation with one cue taken from ``b``:

- ``proprio``: ``b``'s proprioception; with the tabletop benchmark's 9-d layout also
  ``proprio position``, ``proprio orientation`` and ``proprio fingers``, one part of it
  each;
- ``rgb``: ``b``'s image (models with an RGB encoder);
- ``cloud``: ``b``'s whole point cloud;
- ``cloud objects``: ``b``'s points at or below ``--split-height`` (the scene: table,
  objects, basket) with ``a``'s points above it (the gripper, once it has left its home
  pose and before it descends to the objects);
- ``cloud gripper``: the reverse, ``a``'s scene with ``b``'s gripper.

Each row is the mean distance from the end of the predicted chunk (step ``t + Ta - 1``) to
where demonstration ``a`` and demonstration ``b`` are then. A cue the policy reads moves its
chunk from ``a``'s path towards ``b``'s; a cue it ignores leaves the chunk on ``a``'s. On the
benchmark's tabletop the tallest object's top is 0.855 m (the soup can on a 0.755 m table),
hence the default split of 0.88 m. The diffusion noise is seeded per window, so the rows
repeat. ``results/tabletop/v3/pick_soup_L1/notes.md`` reads these figures.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import torch

from dipole_trl import keys
from dipole_trl.data import DemonstrationBuffer
from dipole_trl.diagnostics.inputs import (
    add_checkpoint_args,
    load_checkpoint_and_data,
    observation_keys,
    observation_window,
)
from dipole_trl.envs.tabletop import TabletopSim

__all__ = ["TABLETOP_PROPRIO", "main", "merge_clouds", "swap_rows"]


def merge_clouds(low: torch.Tensor, high: torch.Tensor, height: float) -> torch.Tensor:
    """``low``'s points at or below ``height`` with ``high``'s above it, ``[N, 3]`` each ->
    ``[N, 3]`` (a seeded draw of ``N`` of them, repeated where fewer)."""
    points = torch.cat([low[low[:, 2] <= height], high[high[:, 2] > height]])
    n = low.shape[0]
    order = torch.randperm(len(points), generator=torch.Generator().manual_seed(0))
    return points[order.repeat(n // len(order) + 1)[:n]]


# The parts of the benchmark's 9-d proprioception (TabletopSim.PROPRIO_DOC), swapped alone.
TABLETOP_PROPRIO = {"position": slice(0, 3), "orientation": slice(3, 7), "fingers": slice(7, 9)}


def swap_rows(policy, buffer: DemonstrationBuffer, *, step: int, pairs: int, height: float):
    """``{cue: [(distance to a's path, distance to b's path) per pair]}`` in metres."""
    ta, read = policy.n_action_steps, observation_keys(policy)
    whole = {"proprio": (keys.PROPRIO_KEY, slice(None))}  # cue -> what is taken from b
    if buffer.episode(0)[keys.PROPRIO_KEY].shape[-1] == TabletopSim.proprio_dim:
        whole |= {f"proprio {part}": (keys.PROPRIO_KEY, s) for part, s in TABLETOP_PROPRIO.items()}
    if keys.RGB_KEY in read:
        whole["rgb"] = (keys.RGB_KEY, slice(None))
    split = {}  # cue -> whether the scene (else the gripper) comes from b
    if keys.POINT_CLOUD_KEY in read:
        whole["cloud"] = (keys.POINT_CLOUD_KEY, slice(None))
        split = {"cloud objects": True, "cloud gripper": False}
    rows = {cue: [] for cue in ["none", *whole, *split]}
    for e in range(0, 2 * pairs, 2):
        if e + 1 >= len(buffer.episodes):
            break
        a, b = buffer.episode(e), buffer.episode(e + 1)
        if step + ta > min(len(a), len(b)):
            continue
        obs_a, obs_b = observation_window(policy, a, step), observation_window(policy, b, step)
        end_a, end_b = a[keys.ACTION_KEY][step + ta - 1, :3], b[keys.ACTION_KEY][step + ta - 1, :3]
        for cue in rows:
            obs = obs_a.clone()
            if cue in whole:
                key, part = whole[cue]
                obs[key][..., part] = obs_b[key][..., part]
            elif cue in split:
                clouds = obs_a[keys.POINT_CLOUD_KEY][0], obs_b[keys.POINT_CLOUD_KEY][0]
                scene, gripper = clouds[::-1] if split[cue] else clouds
                merged = [merge_clouds(s, g, height) for s, g in zip(scene, gripper)]
                obs[keys.POINT_CLOUD_KEY] = torch.stack(merged).unsqueeze(0)
            torch.manual_seed(0)
            end = policy(obs)[keys.ACTION_CHUNK_KEY][0, ta - 1, :3]
            rows[cue].append(((end - end_a).norm().item(), (end - end_b).norm().item()))
    return rows


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.diagnostics.cue_swap", description=__doc__.splitlines()[0]
    )
    add_checkpoint_args(parser)
    parser.add_argument("--steps", type=int, nargs="+", default=[0, 4])
    parser.add_argument("--pairs", type=int, default=8)
    parser.add_argument("--split-height", type=float, default=0.88, help="metres, world z")
    args = parser.parse_args(argv)
    policy, buffer = load_checkpoint_and_data(args)
    print("| step | cue taken from demonstration b | pairs | to a's path (cm) | to b's path (cm) |")
    print("|---:|---|---:|---:|---:|")
    for step in args.steps:
        rows = swap_rows(policy, buffer, step=step, pairs=args.pairs, height=args.split_height)
        for cue, dists in rows.items():
            if dists:
                da = 100 * sum(d[0] for d in dists) / len(dists)
                db = 100 * sum(d[1] for d in dists) / len(dists)
                print(f"| {step} | {cue} | {len(dists)} | {da:.1f} | {db:.1f} |")


if __name__ == "__main__":
    main()
