"""Which input steers a trained policy: its chunk when one cue comes from another demonstration.

Usage::

    python bench/cue_swap.py runs/pick/checkpoint.pt data/pick_soup-L0-96px-512pts-seed42-v2
    python bench/cue_swap.py CKPT DATA --steps 0 4 --pairs 8 --split-height 0.88

For pairs of demonstrations ``(a, b)`` (episodes 0 and 1, 2 and 3, ...) at step ``t``, the
policy sees ``a``'s observation with one cue taken from ``b``:

- ``proprio``: ``b``'s proprioception;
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
repeat. ``docs/results.md`` ("The pick task") reads these figures.
"""

from __future__ import annotations

import argparse

import torch
from tensordict import TensorDict

from dipole_trl import keys
from dipole_trl.checkpoint import load_policy
from dipole_trl.data import DemonstrationBuffer


def merge_clouds(low: torch.Tensor, high: torch.Tensor, height: float) -> torch.Tensor:
    """``low``'s points at or below ``height`` with ``high``'s above it, ``[N, 3]`` each ->
    ``[N, 3]`` (a seeded draw of ``N`` of them, repeated where fewer)."""
    points = torch.cat([low[low[:, 2] <= height], high[high[:, 2] > height]])
    n = low.shape[0]
    order = torch.randperm(len(points), generator=torch.Generator().manual_seed(0))
    return points[order.repeat(n // len(order) + 1)[:n]]


def swap_rows(policy, buffer: DemonstrationBuffer, *, step: int, pairs: int, height: float):
    """``{cue: [(distance to a's path, distance to b's path) per pair]}`` in metres."""
    to, ta = policy.n_obs_steps, policy.n_action_steps
    obs_keys = [k for k in policy.in_keys if isinstance(k, tuple) and k[0] == "observation"]
    cues = ["none", "proprio"]
    if keys.RGB_KEY in obs_keys:
        cues.append("rgb")
    if keys.POINT_CLOUD_KEY in obs_keys:
        cues += ["cloud", "cloud objects", "cloud gripper"]
    rows = {cue: [] for cue in cues}
    for e in range(0, 2 * pairs, 2):
        if e + 1 >= len(buffer.episodes):
            break
        a, b = buffer.episode(e), buffer.episode(e + 1)
        if step + ta > min(len(a), len(b)):
            continue
        steps = torch.arange(step - to + 1, step + 1).clamp(min=0)  # history as in training
        end_a, end_b = a[keys.ACTION_KEY][step + ta - 1, :3], b[keys.ACTION_KEY][step + ta - 1, :3]
        for cue in cues:
            obs = {k: a[k][steps] for k in obs_keys}
            if cue in ("proprio", "rgb", "cloud"):
                key = {"proprio": keys.PROPRIO_KEY, "rgb": keys.RGB_KEY}.get(
                    cue, keys.POINT_CLOUD_KEY
                )
                obs[key] = b[key][steps]
            elif cue == "cloud objects":
                obs[keys.POINT_CLOUD_KEY] = torch.stack(
                    [
                        merge_clouds(pb, pa, height)
                        for pa, pb in zip(
                            a[keys.POINT_CLOUD_KEY][steps], b[keys.POINT_CLOUD_KEY][steps]
                        )
                    ]
                )
            elif cue == "cloud gripper":
                obs[keys.POINT_CLOUD_KEY] = torch.stack(
                    [
                        merge_clouds(pa, pb, height)
                        for pa, pb in zip(
                            a[keys.POINT_CLOUD_KEY][steps], b[keys.POINT_CLOUD_KEY][steps]
                        )
                    ]
                )
            torch.manual_seed(0)
            td = TensorDict({k: v.unsqueeze(0) for k, v in obs.items()}, batch_size=[1])
            end = policy(td)[keys.ACTION_CHUNK_KEY][0, ta - 1, :3]
            rows[cue].append(((end - end_a).norm().item(), (end - end_b).norm().item()))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("data", help="the demonstration dataset the checkpoint was trained on")
    parser.add_argument("--steps", type=int, nargs="+", default=[0, 4])
    parser.add_argument("--pairs", type=int, default=8)
    parser.add_argument("--split-height", type=float, default=0.88, help="metres, world z")
    parser.add_argument("--raw", action="store_true", help="trained weights instead of the EMA")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    policy = load_policy(args.checkpoint, ema=not args.raw)
    buffer = DemonstrationBuffer(args.data, horizon=1)
    print(f"checkpoint {args.checkpoint} ({'raw' if args.raw else 'EMA'}), data {args.data}\n")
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
