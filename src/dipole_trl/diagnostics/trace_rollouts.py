"""A trained policy replayed closed loop on its own demonstrations' layouts, step by step.

Usage::

    python -m dipole_trl.diagnostics.trace_rollouts runs/quick/checkpoint.pt data/close_box-L0-64px-256pts-seed42-v1
    python -m dipole_trl.diagnostics.trace_rollouts CKPT DATA --episodes 10 --raw --trace 0
    python -m dipole_trl.diagnostics.trace_rollouts CKPT DATA --episodes 4 --trace 3 --plot paths.png

Each episode ``k`` of the dataset is replayed in the environment with the same layout
(the generator's ``seed`` and the episode's ``attempt``): the observations at reset are
the demonstration's own. The policy acts closed loop, executing ``n_action_steps`` of
each chunk (after the demonstration's own first ``--demo-steps`` actions, if given: does
the policy pick once it is started on the demonstrated path?). Per episode it prints whether and when the policy succeeds, how far its hand
is from the demonstration's hand at the same step (mean over the demonstration's
length), and the share of executed positions pinned at the edge of the action range
(where the sampler clips ``[-1, 1]``). ``--trace k`` prints episode ``k`` step by step, and
``--plot FILE.png`` draws the traced episodes' hand paths beside the demonstrations'.
It separates "the policy cannot reproduce what it was trained on" from "it does not
generalize" (docs/results.md).
"""

from __future__ import annotations

import argparse
import collections
import statistics
from collections.abc import Sequence

import torch
from tensordict import TensorDict

from dipole_trl import keys
from dipole_trl.checkpoint import load_policy
from dipole_trl.data import DemonstrationBuffer, read_metadata
from dipole_trl.envs import make_env

__all__ = ["main", "plot_paths", "rollout"]


def replay_env(data, episode: int):
    """The environment of demonstration ``episode`` of dataset ``data``: its task, level,
    split, generator seed and the episode's attempt, so that reset is the demonstration's
    layout."""
    meta = read_metadata(data)
    info = meta["info"]
    return make_env(
        info["task"],
        info["level"],
        info["split"],
        seed=info["seed"],
        episode_offset=meta["episodes"][episode]["info"]["attempt"],
        image_size=info["image_size"],
        num_points=info["num_points"],
        variant=info["variant"],
    )


def rollout(
    policy, env, demo, *, max_steps: int, trace: bool = False, demo_steps: int = 0
) -> dict:
    """One closed-loop episode of ``policy`` in ``env`` beside demonstration ``demo``.

    The first ``demo_steps`` actions are the demonstration's, then the policy executes
    ``n_action_steps`` of each chunk. Returns ``success_step`` (``None``: no success),
    ``gap_cm`` (mean distance of the hand to the demonstration's hand at the same step),
    ``pinned`` (share of executed positions at the edge of the action range), and the
    ``path`` / ``demo_path`` of hand positions ``[t, 3]``.
    """
    to, ta = policy.n_obs_steps, policy.n_action_steps
    obs_keys = [k for k in policy.in_keys if isinstance(k, tuple) and k[0] == "observation"]
    lo = policy.action_normalizer.unnormalize(-torch.ones(policy.action_dim))[:3]
    hi = policy.action_normalizer.unnormalize(torch.ones(policy.action_dim))[:3]
    td = env.reset()
    history = collections.deque([td.select(*obs_keys).clone()] * to, maxlen=to)
    gaps, pinned, success_step = [], 0, None
    path, demo_path = [], []  # [t, 3] hand and demonstrated hand positions
    for t in range(max_steps):
        j = t - demo_steps  # the policy's step; before 0, the demonstration acts
        if j >= 0 and j % ta == 0:
            obs = torch.stack(list(history)).unsqueeze(0)
            obs = TensorDict({k: obs[k] for k in obs_keys}, batch_size=[1])
            chunk = policy(obs)[keys.ACTION_CHUNK_KEY][0]
        action = demo[keys.ACTION_KEY][t] if j < 0 else chunk[j % ta]
        pinned += int(
            ((action[:3] - lo).abs() < 1e-3).any() or ((action[:3] - hi).abs() < 1e-3).any()
        )
        td.set(keys.ACTION_KEY, action)
        td = env.step(td)["next"]
        history.append(td.select(*obs_keys).clone())
        hand = td[keys.PROPRIO_KEY][:3]
        demo_hand = demo[keys.PROPRIO_KEY][min(t + 1, len(demo) - 1)][:3]
        if t + 1 < len(demo):
            gaps.append((hand - demo_hand).norm().item())
        path.append(hand.tolist())
        demo_path.append(demo_hand.tolist())
        if trace:
            print(
                f"  step {t:2d}  hand {[round(v, 3) for v in hand.tolist()]}  "
                f"demo {[round(v, 3) for v in demo_hand.tolist()]}  success {bool(td['success'])}"
            )
        if bool(td["success"]):
            success_step = t + 1
            break
    return {
        "success_step": success_step,
        "gap_cm": 100 * statistics.mean(gaps) if gaps else float("nan"),
        "pinned": pinned / (t + 1),
        "path": path,
        "demo_path": demo_path[: len(demo) - 1],
    }


def plot_paths(traced: dict[int, dict], out: str) -> None:
    """Top view (x, y) and height (z) over time of each traced episode: policy vs demonstration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(traced), 2, figsize=(10, 3.6 * len(traced)), squeeze=False)
    for (ax_xy, ax_z), (e, r) in zip(axes, traced.items()):
        hand, demo = torch.tensor(r["path"]), torch.tensor(r["demo_path"])
        ax_xy.plot(demo[:, 0], demo[:, 1], "k-", label="demonstration")
        ax_xy.plot(hand[:, 0], hand[:, 1], "C1-", label="policy, closed loop")
        grasp = demo[demo[:, 2].argmin()]
        ax_xy.plot(grasp[0], grasp[1], "k*", ms=12, label="demonstrated grasp")
        ax_xy.plot(hand[0, 0], hand[0, 1], "ko", ms=5, label="start")
        ax_xy.set(xlabel="x (m)", ylabel="y (m)", title=f"episode {e}: top view", aspect="equal")
        ax_xy.legend(fontsize=7)
        ax_z.plot(demo[:, 2], "k-", label="demonstration")
        ax_z.plot(hand[:, 2], "C1-", label="policy")
        ax_z.set(xlabel="step", ylabel="hand height z (m)", title=f"episode {e}: height")
        ax_z.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.diagnostics.trace_rollouts", description=__doc__.splitlines()[0]
    )
    parser.add_argument("checkpoint")
    parser.add_argument("data", help="the demonstration dataset the checkpoint was trained on")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--raw", action="store_true", help="trained weights instead of the EMA")
    parser.add_argument("--trace", type=int, nargs="*", default=[], help="episodes to print")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--plot", default=None, help="PNG of the --trace episodes' hand paths")
    parser.add_argument(
        "--demo-steps",
        type=int,
        default=0,
        help="execute the demonstration's first K actions, then the policy's (0: policy only)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    policy = load_policy(args.checkpoint, ema=not args.raw)
    meta = read_metadata(args.data)
    info = meta["info"]
    buffer = DemonstrationBuffer(args.data, horizon=1)
    print(f"checkpoint {args.checkpoint} ({'raw' if args.raw else 'EMA'}), data {args.data}\n")
    print("| episode | demo steps | success at step | mean hand gap (cm) | pinned at range edge |")
    print("|---:|---:|---:|---:|---:|")
    results, traced = [], {}
    for e in range(min(args.episodes, len(buffer.episodes))):
        env = replay_env(args.data, e)
        demo = buffer.episode(e)
        r = rollout(
            policy,
            env,
            demo,
            max_steps=info["max_steps"],
            trace=e in args.trace,
            demo_steps=min(args.demo_steps, len(demo)),
        )
        results.append(r)
        if e in args.trace:
            traced[e] = r
        print(
            f"| {e} | {len(demo)} | {r['success_step'] or '-'} | {r['gap_cm']:.1f} "
            f"| {100 * r['pinned']:.0f} % |",
            flush=True,  # an episode takes tens of seconds: show each row as it comes
        )
        env.close()
    wins = sum(r["success_step"] is not None for r in results)
    print(
        f"\n{wins} / {len(results)} demonstrations reproduced; mean hand gap "
        f"{statistics.mean(r['gap_cm'] for r in results):.1f} cm"
    )
    if args.plot and traced:
        plot_paths(traced, args.plot)
        print(f"paths of episodes {sorted(traced)}: {args.plot}")


if __name__ == "__main__":
    main()
