"""Training-step and inference time of every encoder of the comparison, at one layout.

Usage::

    python bench/bench_baselines.py DATASET [--models dipole rgbd_vit ...] [--batch-size 32] \\
        [--steps 5] [--threads 2] [--paper-size]

On real demonstration windows of ``DATASET`` (its image size and point count), each
model does one warm-up step, then ``--steps`` timed AdamW steps of ``DiffusionLoss`` at
the quick preset's layout (1 observation step, horizon 16, U-Net [64, 128, 256]; the ViTs
and the SpUNet at their ``cpu`` sizes unless ``--paper-size``), then one timed batch-1
DDIM-10 chunk. Prints one JSON line per model: parameters, median step seconds, samples
a second, chunk seconds. Time nothing while another process runs on the machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from dipole_trl import DiffusionLoss, keys, make_policy
from dipole_trl.data import load_demonstrations
from dipole_trl.policy import count_parameters
from dipole_trl.configs.run import preset_policy_fields

MODELS = (
    "dipole",
    "rgb_resnet18",
    "rgbd_resnet18",
    "rgbd_vit",
    "rgbd_multimae",
    "pc_dp3",
    "pc_ponderv2",
)
# the quick preset's window and U-Net, with DDIM-10 for the chunk timings
LAYOUT = {
    **{
        k: preset_policy_fields("quick")[k]
        for k in ("n_obs_steps", "horizon", "n_action_steps", "down_dims")
    },
    "sampler": "ddim",
    "num_inference_steps": 10,
}


def bench(name: str, dataset: str, *, batch_size: int, steps: int, paper_size: bool) -> dict:
    buffer = load_demonstrations(
        dataset, horizon=16, n_obs_steps=1, n_action_steps=8, batch_size=batch_size, seed=42
    )
    sample = buffer.sample()
    size = {} if paper_size else dict(vit_config="cpu", spunet_config="cpu")
    policy = make_policy(
        name,
        action_dim=9,
        proprio_dim=9,
        image_size=int(sample[keys.RGB_KEY].shape[-1]),
        num_points=int(sample[keys.POINT_CLOUD_KEY].shape[-2]),
        **LAYOUT,
        **size,
    )
    policy.set_normalization(buffer.normalizer_stats())
    loss_fn = DiffusionLoss(policy)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    times = []
    for step in range(steps + 1):
        batch = buffer.sample()
        start = time.perf_counter()
        loss = loss_fn(batch)["loss_diffusion"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if step:
            times.append(time.perf_counter() - start)
    obs = batch[:1].exclude(keys.ACTION_KEY, keys.ACTION_PAD_KEY)
    policy.eval()
    start = time.perf_counter()
    policy(obs.clone())
    chunk = time.perf_counter() - start
    step_s = statistics.median(times)
    return {
        "model": name,
        "parameters": count_parameters(policy),
        "encoder_parameters": count_parameters(policy.obs_encoder),
        "batch_size": batch_size,
        "step_s": round(step_s, 3),
        "samples_per_s": round(batch_size / step_s, 1),
        "chunk_ddim10_s": round(chunk, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--paper-size", action="store_true", help="ViT-B/16 and PonderV2's SpUNet")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(42)
    for name in args.models:
        print(
            json.dumps(
                bench(
                    name,
                    args.dataset,
                    batch_size=args.batch_size,
                    steps=args.steps,
                    paper_size=args.paper_size,
                )
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
