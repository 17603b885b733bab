"""Evaluate a saved checkpoint on any task, level and split.

Usage::

    python recipes/evaluate_checkpoint.py runs/quick/checkpoint.pt --task close_box --level L1 --split ood
    python recipes/evaluate_checkpoint.py runs/quick/checkpoint.pt --masked rgb --trials 50
    python recipes/evaluate_checkpoint.py CKPT --sampler ddim --num-inference-steps 10 --out runs/eval
    python recipes/evaluate_checkpoint.py CKPT --blind-data data/close_box-L0-64px-512pts-seed42

The EMA weights are evaluated (``--raw`` for the trained weights). Prints the markdown
table and writes ``results.json`` / ``results.md`` / ``success.png`` to ``--out``; with
``--blind-data`` the blind baseline (mean demonstration of that dataset replayed open
loop) is run on the same episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dipole_trl.checkpoint import build_policy, load_checkpoint, load_policy
from dipole_trl.data import DemonstrationBuffer
from dipole_trl.eval import blind_replay, evaluate, plot_success, results_table


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("checkpoint", help="a checkpoint written by recipes/offline_dipole.py")
    parser.add_argument("--task", default=None, help="benchmark task (default: the checkpoint's)")
    parser.add_argument("--level", default=None, help="L0, L1 or L2 (default: the checkpoint's)")
    parser.add_argument("--split", nargs="+", default=["iid", "ood"], help="iid and/or ood")
    parser.add_argument(
        "--masked", nargs="+", default=["none"], help="none, rgb and/or point_cloud"
    )
    parser.add_argument(
        "--variant", default=None, help="a zero-shot variant of dipole_trl.envs.VARIANTS"
    )
    parser.add_argument("--trials", type=int, default=100, help="trials per split and masking")
    parser.add_argument("--envs", type=int, default=10, help="environments stepped together")
    parser.add_argument("--parallel", action="store_true", help="environments in worker processes")
    parser.add_argument(
        "--seed", type=int, default=None, help="evaluation stream (default: as in training)"
    )
    parser.add_argument(
        "--sampler", choices=["ddpm", "ddim"], default=None, help="override the sampler"
    )
    parser.add_argument(
        "--num-inference-steps", type=int, default=None, help="override the denoising steps"
    )
    parser.add_argument(
        "--raw", action="store_true", help="evaluate the trained weights, not the EMA"
    )
    parser.add_argument(
        "--untrained",
        action="store_true",
        help="also evaluate the network with its initial weights (the training seed's)",
    )
    parser.add_argument(
        "--blind-data", default=None, help="demonstration dataset for the blind baseline"
    )
    parser.add_argument("--videos", type=int, default=0, help="rollout videos per split")
    parser.add_argument(
        "--out", default=None, help="where to write results (default: next to the checkpoint)"
    )
    args = parser.parse_args(argv)

    state = load_checkpoint(args.checkpoint)
    config = state.get("config", {})
    task = args.task or config.get("task")
    level = args.level or config.get("level", "L0")
    if task is None:
        parser.error("--task is required: the checkpoint does not name one")
    seed = args.seed if args.seed is not None else int(config.get("seed", 42)) + 1_000
    policy = load_policy(args.checkpoint, ema=not args.raw)
    if args.sampler:
        policy.sampler = args.sampler
    if args.num_inference_steps:
        policy.num_inference_steps = args.num_inference_steps
    untrained = None
    if args.untrained:  # as the training recipe builds it: same seed, same normalization
        untrained = build_policy(state["policy"], seed=int(config.get("seed", 42))).eval()
        norms = {k: v for k, v in policy.state_dict().items() if "normalizer" in k}
        untrained.load_state_dict(norms, strict=False)
        untrained.sampler, untrained.num_inference_steps = (
            policy.sampler,
            policy.num_inference_steps,
        )
    out = Path(args.out) if args.out else Path(args.checkpoint).parent / "eval"
    out.mkdir(parents=True, exist_ok=True)

    blind_source = None
    if args.blind_data:
        blind_source = DemonstrationBuffer(args.blind_data, horizon=1)
    results = []
    for split in args.split:
        common = dict(
            task=task,
            level=level,
            split=split,
            num_trials=args.trials,
            num_envs=args.envs,
            seed=seed + (0 if split == "iid" else 1),
            parallel=args.parallel,
            variant=args.variant,
        )
        for masked in args.masked:
            results.append(
                {
                    "policy": state["policy"]["name"],
                    **evaluate(
                        policy,
                        masked_modality=masked,
                        video_dir=out / "videos" if args.videos else None,
                        num_videos=args.videos,
                        **common,
                    ),
                }
            )
        if untrained is not None:
            results.append({"policy": "untrained", **evaluate(untrained, progress=False, **common)})
        if blind_source is not None:
            results.append(blind_replay(blind_source, **common))
    (out / "results.json").write_text(
        json.dumps({"checkpoint": str(args.checkpoint), "results": results}, indent=2)
    )
    table = results_table(results)
    (out / "results.md").write_text(table + "\n")
    plot_success(results, out / "success.png")
    print(table)
    return results


if __name__ == "__main__":
    main()
