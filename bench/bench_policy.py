"""Benchmark of the DIPOLE policy: parameters per part, inference and training-step time.

Usage::

    python bench/bench_policy.py                 # paper configuration and the small preset
    python bench/bench_policy.py --preset small  # the small preset only (~1 min)
    python bench/bench_policy.py --threads 1
    python bench/bench_policy.py --preset quick --train-batches 32 --precisions fp32 bf16

    # the recipe's quick preset exactly (its policy fields, batch 32, its precision):
    # the plain and the optimized training step, interleaved in one run
    python bench/bench_policy.py --compare-step quick --repeats 20
    python bench/bench_policy.py --compare-step quick --repeats 20 --fp32-reference

Prints markdown tables; the latest figures are kept in ``docs/performance.md``.
Timings are medians over ``--repeats`` runs after one warm-up run.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch
from tensordict import TensorDict

from dipole_trl import EMA, DiffusionLoss, keys, make_lr_scheduler, make_optimizer, make_policy
from dipole_trl.checkpoint import build_policy
from dipole_trl.policy import count_parameters
from dipole_trl.configs.run import PRESETS as RUN_PRESETS
from dipole_trl.configs.run import TrainConfig, preset_policy_fields
from dipole_trl.optim import autocast_dtype

PRESETS = {
    # Table S1 of the paper.
    "paper": dict(image_size=256, num_points=4096),
    # A CPU-sized preset: smaller images, points and U-Net, same architecture otherwise.
    "small": dict(image_size=96, num_points=1024, down_dims=(64, 128, 256)),
    # The recipe's quick preset (recipes/offline_dipole.py) with To 2, as measured in
    # docs/performance.md; the preset itself now observes one step (To 1).
    "quick": dict(
        image_size=64,
        num_points=256,
        down_dims=(64, 128, 256),
        n_obs_steps=2,
        horizon=16,
        n_action_steps=8,
    ),
}


def make_batch(policy, batch_size: int) -> TensorDict:
    b, to, s, n = batch_size, policy.n_obs_steps, policy.image_size, policy.num_points
    return TensorDict(
        {
            keys.RGB_KEY: torch.randint(0, 256, (b, to, 3, s, s), dtype=torch.uint8),
            keys.POINT_CLOUD_KEY: torch.randn(b, to, n, 3),
            keys.PROPRIO_KEY: torch.randn(b, to, policy.proprio_dim),
            keys.ACTION_KEY: torch.rand(b, policy.horizon, policy.action_dim) * 2 - 1,
            keys.ACTION_PAD_KEY: torch.zeros(b, policy.horizon, dtype=torch.bool),
        },
        batch_size=[b],
    )


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def parameter_rows(policy) -> list[tuple[str, int]]:
    enc = policy.obs_encoder
    parts = [
        ("RGB encoder (ResNet-18, GroupNorm)", enc.rgb_encoder),
        ("point-cloud encoder (PointNet)", enc.point_encoder),
        ("proprio encoder (MLP)", enc.proprio_encoder),
        ("fusion (projections + cross-attention)", enc.fusion),
        ("U-Net", policy.unet),
    ]
    rows = [(name, count_parameters(m)) for name, m in parts if m is not None]
    rows.append(("total", count_parameters(policy)))
    return rows


def bench_preset(
    name: str,
    repeats: int,
    train_batches: list[int],
    precisions: list[str],
    num_points: int | None = None,
) -> None:
    torch.manual_seed(42)
    settings = {**PRESETS[name], **({"num_points": num_points} if num_points else {})}
    policy = make_policy("dipole", action_dim=9, proprio_dim=9, **settings)
    print(f"\n### {name}: {settings}\n")
    print("| part | parameters |\n|---|---:|")
    for part, n in parameter_rows(policy):
        print(f"| {part} | {n:,} |")

    policy.eval()
    one = make_batch(policy, 1)
    cond = policy.encode(one).reshape(1, -1)
    noisy = torch.randn(1, policy.horizon, policy.action_dim)
    rows = []
    with torch.inference_mode():
        rows.append(
            (
                "U-Net forward, batch 1",
                timed(lambda: policy.predict_noise(noisy, torch.tensor(5), cond), repeats * 5),
            )
        )
        rows.append(
            (
                "RGB encoder, batch 1 x 1 frame",
                timed(
                    lambda: policy.obs_encoder.rgb_encoder(
                        torch.randn(1, 3, policy.image_size, policy.image_size)
                    ),
                    repeats * 3,
                ),
            )
        )
        rows.append(
            (
                "point encoder, batch 1 x 1 cloud",
                timed(
                    lambda: policy.obs_encoder.point_encoder(torch.randn(1, policy.num_points, 3)),
                    repeats * 3,
                ),
            )
        )
        for sampler, steps in (("ddpm", 100), ("ddim", 10)):
            policy.set_sampler(sampler, steps)
            rows.append(
                (
                    f"one chunk, batch 1, {sampler.upper()}-{steps} (encode + sample)",
                    timed(lambda: policy(one.clone()), repeats),
                )
            )

    policy.train()
    loss_fn = DiffusionLoss(policy)
    opt = make_optimizer(policy)
    for b in train_batches:
        batch = make_batch(policy, b)

        frames = torch.rand(b * policy.n_obs_steps, 3, policy.image_size, policy.image_size)
        clouds = torch.randn(b * policy.n_obs_steps, policy.num_points, 3)
        for precision in precisions:
            bf16 = precision == "bf16"
            for label, encoder, x in (
                ("RGB encoder", policy.obs_encoder.rgb_encoder, frames),
                ("point encoder", policy.obs_encoder.point_encoder, clouds),
            ):

                def encode(encoder=encoder, x=x, bf16=bf16):
                    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                        y = encoder(x)
                    y.float().sum().backward()

                rows.append(
                    (
                        f"{label} forward + backward, {len(x)} inputs ({b} x To), {precision}",
                        timed(encode, max(1, repeats // 2)),
                    )
                )

            def step(batch=batch, bf16=bf16):
                opt.zero_grad(set_to_none=True)
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                    loss = loss_fn(batch)["loss_diffusion"]
                loss.backward()
                opt.step()

            rows.append(
                (
                    f"training step, batch {b}, {precision} (forward + backward + AdamW)",
                    timed(step, max(1, repeats // 2)),
                )
            )
    print("\n| measurement | time |\n|---|---:|")
    for label, seconds in rows:
        print(f"| {label} | {seconds * 1e3:,.1f} ms |")


#: The step's forms: (label, channels-last ResNet, fused AdamW). The first is the step as
#: it was before the speed work, the last the library default.
FP32_REFERENCE = "plain, fp32 (reference)"
STEP_FORMS = (
    ("plain (NCHW, AdamW loop)", False, False),
    ("fused AdamW only", False, True),
    ("channels-last ResNet only", True, False),
    ("optimized (library default)", True, True),
)


def make_training_step(policy, batch, *, channels_last: bool, fused: bool, amp, lr, steps):
    """The recipe's training step: forward (autocast), backward, AdamW, schedule, EMA.

    ``channels_last`` lays the ResNet out NHWC (else NCHW); ``fused`` takes AdamW's fused
    kernel (else its per-parameter loop). Both on is the library default.
    """
    rgb = getattr(policy.obs_encoder, "rgb_encoder", None)
    if rgb is not None and hasattr(rgb, "set_memory_format"):
        rgb.set_memory_format(torch.channels_last if channels_last else torch.contiguous_format)
    loss_fn = DiffusionLoss(policy)
    opt = make_optimizer(policy, lr=lr, fused=None if fused else False)
    sched = make_lr_scheduler(opt, num_training_steps=steps, num_warmup_steps=min(100, steps))
    ema = EMA(policy)

    def step():
        with torch.autocast("cpu", dtype=amp or torch.float32, enabled=amp is not None):
            loss = loss_fn(batch)["loss_diffusion"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        ema.update(policy)
        return loss

    return step


def compare_step(name: str, repeats: int, fp32_reference: bool = False) -> None:
    """The step's four forms (:data:`STEP_FORMS`) of a recipe preset, interleaved, same batch.

    ``fp32_reference`` adds the plain step in fp32, whatever the preset's precision
    resolves to here: what the library ran on this CPU before ``auto`` chose bf16 for it.
    """
    run_fields = RUN_PRESETS[name][1]
    batch_size = run_fields.get("batch_size", TrainConfig.batch_size)
    precision = run_fields.get("precision", TrainConfig.precision)
    lr = run_fields.get("lr", TrainConfig.lr)
    amp = autocast_dtype(precision, "cpu")
    fields = preset_policy_fields(name, "dipole")
    steps = {}
    forms = [(label, channels_last, fused, amp) for label, channels_last, fused in STEP_FORMS]
    if fp32_reference and amp is not None:
        forms.insert(0, (FP32_REFERENCE, False, False, None))
    for label, channels_last, fused, form_amp in forms:
        torch.manual_seed(42)
        policy = build_policy(dict(model="dipole", action_dim=10, proprio_dim=10, **fields))
        policy.train()
        batch = make_batch(policy, batch_size)
        steps[label] = make_training_step(
            policy,
            batch,
            channels_last=channels_last,
            fused=fused,
            amp=form_amp,
            lr=lr,
            steps=10 * repeats,
        )
    print(f"\n### training step of the recipe's `{name}` preset\n")
    print(
        f"policy fields {fields}; batch {batch_size}, precision {precision} -> "
        f"{'bf16 autocast' if amp is not None else 'fp32'}\n"
    )
    for step in steps.values():  # warm-up
        step()
    times = {label: [] for label in steps}
    for _ in range(repeats):
        for label, step in steps.items():
            start = time.perf_counter()
            step()
            times[label].append(time.perf_counter() - start)
    plain = statistics.median(times[STEP_FORMS[0][0]])
    print("| step | median | 10th-90th percentile | plain / this |\n|---|---:|---:|---:|")
    for label, seconds in times.items():
        q = statistics.quantiles(seconds, n=10)
        median = statistics.median(seconds)
        print(
            f"| {label} | {median * 1e3:,.1f} ms | {q[0] * 1e3:,.0f}-{q[-1] * 1e3:,.0f} ms | "
            f"{plain / median:.2f}x |"
        )
    fast = statistics.median(times[STEP_FORMS[-1][0]])
    print(f"\nspeed-up (plain / optimized, medians): {plain / fast:.2f}x")
    if FP32_REFERENCE in times:
        reference = statistics.median(times[FP32_REFERENCE])
        print(f"speed-up (plain fp32 / optimized, medians): {reference / fast:.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", choices=["all", *PRESETS], default="all")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--train-batches", type=int, nargs="+", default=[8, 32])
    parser.add_argument(
        "--precisions",
        nargs="+",
        choices=["fp32", "bf16"],
        default=["fp32"],
        help="training-step autocast (bf16 pays off on CPUs with AMX and on GPUs)",
    )
    parser.add_argument("--num-points", type=int, default=None, help="override the preset's")
    parser.add_argument(
        "--compare-step",
        metavar="RECIPE_PRESET",
        default=None,
        choices=sorted(RUN_PRESETS),
        help="only time the plain against the optimized training step of a recipe preset",
    )
    parser.add_argument(
        "--fp32-reference",
        action="store_true",
        help="with --compare-step: also time the plain step in fp32 where the preset runs bf16",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} threads, {platform.processor() or platform.machine()}"
    )
    if args.compare_step:
        compare_step(args.compare_step, args.repeats, args.fp32_reference)
        return
    for name in PRESETS if args.preset == "all" else [args.preset]:
        bench_preset(name, args.repeats, args.train_batches, args.precisions, args.num_points)


if __name__ == "__main__":
    main()
