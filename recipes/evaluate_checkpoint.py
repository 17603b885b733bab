"""Evaluate a saved checkpoint on any task, level and split, through the library's suite.

Usage::

    python recipes/evaluate_checkpoint.py runs/quick/checkpoint.pt --task close_box --level L1 --split ood
    python recipes/evaluate_checkpoint.py runs/quick/checkpoint.pt --masked rgb --trials 50
    python recipes/evaluate_checkpoint.py CKPT --sampler ddim --num-inference-steps 10 --out runs/eval
    python recipes/evaluate_checkpoint.py CKPT --untrained --blind-data data/close_box-L0-64px-256pts-seed42-v2

The EMA weights are evaluated (``--raw`` for the trained weights) on the device given
(``--device cuda``). The episodes are those of the training recipe for the same seed
(:func:`dipole_trl.evaluation.eval_stream`), so the rows equal the recipe's for the same
cell. Prints the markdown table and writes ``results.json`` / ``results.md`` /
``success.png`` to ``--out`` (``results.json`` holds the run's configuration and, as
``train.steps``, the checkpoint's step: an intermediate checkpoint is a point of a
success-against-steps curve, ``python -m dipole_trl.experiments.steps``); with ``--blind-data`` the blind baseline (the mean
demonstration of that dataset replayed open loop) runs on the same episodes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dipole_trl.checkpoint import build_policy, load_checkpoint, load_policy
from dipole_trl.configs.scene import Scene
from dipole_trl.data import DemonstrationBuffer
from dipole_trl.evaluation import make_cases, plot_success, results_table, run_suite, write_results
from dipole_trl.modules.baselines import pretrained_from


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("checkpoint", help="a checkpoint written by recipes/offline_dipole.py")
    parser.add_argument("--task", default=None, help="benchmark task (default: the checkpoint's)")
    parser.add_argument("--level", default=None, help="L0, L1 or L2 (default: the checkpoint's)")
    parser.add_argument("--split", nargs="+", default=["iid", "ood"], choices=["iid", "ood"])
    parser.add_argument(
        "--masked", nargs="+", default=["none"], choices=["none", "rgb", "point_cloud", "both"]
    )
    parser.add_argument(
        "--variant", default=None, help="a zero-shot variant (dipole_trl.envs.VARIANTS)"
    )
    parser.add_argument("--trials", type=int, default=100, help="trials per split and masking")
    parser.add_argument("--envs", type=int, default=10, help="environments stepped together")
    parser.add_argument("--parallel", action="store_true", help="environments in worker processes")
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="the run's seed (default: the checkpoint's); sets the episodes",
    )
    parser.add_argument("--device", default="cpu", help="where the policy runs")
    parser.add_argument("--sampler", choices=["ddpm", "ddim"], default=None)
    parser.add_argument("--num-inference-steps", type=int, default=None)
    parser.add_argument("--raw", action="store_true", help="the trained weights, not the EMA")
    parser.add_argument(
        "--untrained",
        action="store_true",
        help="also the network with its initial weights (the training seed's)",
    )
    parser.add_argument("--blind-data", default=None, help="dataset for the blind baseline")
    parser.add_argument("--videos", type=int, default=0, help="rollout videos per split")
    parser.add_argument("--out", default=None, help="results directory (default: CKPT/../eval)")
    args = parser.parse_args(argv)

    state = load_checkpoint(args.checkpoint)
    run = state.get("config", {})
    runtime = run.get("runtime") or {}
    task, level = args.task or run.get("task"), args.level or run.get("level", "L0")
    if task is None:
        parser.error("--task is required: the checkpoint does not name one")
    seed = args.seed if args.seed is not None else int(run.get("seed", 42))
    policy = load_policy(args.checkpoint, ema=not args.raw, map_location=args.device)
    policy.set_sampler(args.sampler, args.num_inference_steps)
    for modality in args.masked:  # before any env is built, naming the flag
        try:
            with policy.masked(modality):
                pass
        except ValueError as err:
            parser.error(f"--masked {modality}: {err}")
    baselines, untrained, blind = [], None, None
    if args.untrained:  # as the training recipe builds it: same seed, same normalization
        untrained = build_policy(policy.config, seed=seed).to(args.device)
        norms = {k: v for k, v in policy.state_dict().items() if "normalizer" in k}
        untrained.load_state_dict(norms, strict=False)
        baselines.append("untrained")
    if args.blind_data:  # actions only: no observation is read for the blind baseline
        blind = DemonstrationBuffer(args.blind_data, horizon=1, obs_keys=[])
        baselines.append("blind")
    try:  # the scene evaluated: the flags over the checkpoint's run, the policy's sizes
        scene = Scene(
            task,
            level,
            variant=args.variant,
            image_size=policy.config.image_size,
            num_points=policy.config.num_points,
            seed=seed,
        )
    except ValueError as err:
        parser.error(str(err))
    cases = make_cases(scene, splits=args.split, masked=args.masked, trials=args.trials)
    out = Path(args.out) if args.out else Path(args.checkpoint).parent / "eval"
    rows = run_suite(
        policy,
        cases,
        seed=scene.seed,
        baselines=baselines,
        untrained=untrained,
        demonstrations=blind,
        num_envs=args.envs,
        parallel=args.parallel,
        video_dir=out / "videos" if args.videos else None,
        num_videos=args.videos,
    )
    write_results(
        out / "results.json",
        rows,
        model=policy.config.model,
        task=task,
        level=level,
        seed=seed,
        preset=run.get("preset"),
        pretrained=pretrained_from(policy),
        checkpoint=str(args.checkpoint),
        config=run or None,  # the run's own record: the tables compare it like a cell's
        **({"train": {"steps": int(state["step"]), "precision": runtime.get("precision")}}
           if "step" in state else {}),  # a checkpoint of the training job knows its step
    )  # fmt: skip
    table = results_table(rows)
    (out / "results.md").write_text(table + "\n")
    plot_success(rows, out / "success.png")
    print(table)
    return rows


if __name__ == "__main__":
    main()
