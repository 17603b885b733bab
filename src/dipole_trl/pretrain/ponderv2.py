"""In-domain PonderV2 pretraining of ``pc_ponderv2``'s SpUNet on a demonstration dataset.

Usage::

    python -m dipole_trl.pretrain.ponderv2 DATASET_DIR --out CKPT [--steps 2000] \\
        [--batch-size 16] [--rays 512] [--lr 1e-3] [--config ponderv2|cpu] [--seed 42]

No PonderV2 weights can be downloaded in this project's environments, so ``pc_ponderv2``
either trains from scratch or starts from an encoder pretrained here with PonderV2's
rendering objective (:class:`~dipole_trl.modules.ponder.PonderV2Renderer`: the SpUNet's
voxel features -> a feature volume -> an SDF / colour field -> NeuS-rendered colour and
depth, compared with the frame's own RGB-D image) on every frame of the dataset
(``("observation", "point_cloud")`` as input; ``"rgb"``, ``"depth"``, ``"intrinsics"``,
``"extrinsics"`` as the rendering targets). Rays go through pixels whose surface lies in
the dataset's workspace (``metadata.json`` ``info.workspace``, the box the point clouds
are cropped to); the volume spans that box plus ``margin`` (5 cm) on every side. The
checkpoint is one ``torch.save`` file of plain containers (loads with
``weights_only=True``), written to a temporary name, flushed and renamed::

    format   "dipole_trl.ponderv2_encoder"     version  1
    encoder_config  {"config", "channels", "layers", "voxel_size", "in_channels", "out_dim"}
    encoder         the SpUNetEncoder's state_dict
    pretraining     {"dataset", "task", "level", "benchmark_version", "steps", "batch_size",
                     "rays", "lr", "seed", "bounds", "margin", "first_loss", "final_loss",
                     "first_depth_error", "final_depth_error", "seconds"}

:func:`load_pretrained_encoder` puts it into a policy's (or a bare) SpUNet and sets its
``pretrained_from`` to the checkpoint path, which the policy's own checkpoints keep. The
renderer is not saved: the policy uses only the encoder (the pooled feature's projection
is not pretrained either; it is the policy's and starts from its own initialization).
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dipole_trl.checkpoint import save_atomic
from dipole_trl.data import load_demonstrations, read_metadata
from dipole_trl.keys import (
    DEPTH_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    POINT_CLOUD_KEY,
    RGB_KEY,
)
from dipole_trl.modules.ponder import PonderV2Renderer, sample_rays
from dipole_trl.modules.spunet import SPUNET_CONFIGS, SpUNetEncoder
from dipole_trl.pretrain import find_encoder
from dipole_trl.pretrain.loop import dataset_record, parse_command, pretraining_loop, write_summary
from dipole_trl.optim import make_lr_scheduler

__all__ = [
    "ENCODER_FORMAT",
    "ENCODER_VERSION",
    "pretrain_ponderv2",
    "save_encoder_checkpoint",
    "load_pretrained_encoder",
    "main",
]

logger = logging.getLogger(__name__)

ENCODER_FORMAT = "dipole_trl.ponderv2_encoder"
ENCODER_VERSION = 1
_KEYS = [POINT_CLOUD_KEY, RGB_KEY, DEPTH_KEY, INTRINSICS_KEY, EXTRINSICS_KEY]


def _workspace(root: Path, meta: dict) -> list[list[float]]:
    box = meta.get("info", {}).get("workspace")
    if box is None:
        raise ValueError(
            f"{root / 'metadata.json'}: info.workspace is missing; PonderV2 pretraining needs "
            "the [[low xyz], [high xyz]] box the point clouds were cropped to (pass bounds=)"
        )
    return [[float(v) for v in row] for row in box]


def pretrain_ponderv2(
    dataset: str | os.PathLike,
    *,
    out: str | os.PathLike,
    steps: int = 2000,
    batch_size: int = 16,
    rays: int = 512,
    lr: float = 1e-3,
    weight_decay: float = 0.01,
    config: str = "ponderv2",
    voxel_size: float = 0.005,
    out_dim: int = 128,
    bounds: Any = None,
    margin: float = 0.05,
    renderer_kwargs: dict | None = None,
    seed: int = 42,
    log_every: int = 50,
) -> dict[str, Any]:
    """Pretrains a :class:`SpUNetEncoder` by rendering the RGB-D frames of ``dataset``.

    AdamW, 5 % linear warmup then cosine decay to 0.

    Returns:
        the checkpoint's ``pretraining`` dict plus ``"losses"`` and ``"depth_errors"``
        (every step's total loss and mean absolute rendered-depth error in metres).

    Raises:
        KeyError: the dataset lacks one of the keys; ValueError: no workspace to bound
            the volume, or an unknown ``config``.
    """
    if config not in SPUNET_CONFIGS:
        raise ValueError(f"config: got {config!r}, expected one of {sorted(SPUNET_CONFIGS)}")
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    root = Path(dataset)
    meta = read_metadata(root)
    box_list = _workspace(root, meta) if bounds is None else torch.as_tensor(bounds).tolist()
    box = torch.as_tensor(box_list, dtype=torch.float32)
    buffer = load_demonstrations(
        root, horizon=1, obs_keys=_KEYS, batch_size=batch_size, with_replacement=True, seed=seed
    )
    encoder = SpUNetEncoder(voxel_size=voxel_size, out_dim=out_dim, **SPUNET_CONFIGS[config])
    # the volume reaches `margin` beyond the workspace: surfaces on its faces (the table)
    # get samples and features behind them
    renderer = PonderV2Renderer(
        encoder.voxel_channels,
        torch.stack([box[0] - margin, box[1] + margin]),
        **(renderer_kwargs or {}),
    )
    params = [p for n, p in encoder.named_parameters() if not n.startswith("projection")]
    params += list(renderer.parameters())
    optimizer = torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
    scheduler = make_lr_scheduler(
        optimizer, num_training_steps=steps, num_warmup_steps=max(1, steps // 20)
    )
    depth_errors: list[float] = []
    start = time.monotonic()
    encoder.train()
    renderer.train()

    def step_losses(batch):
        out_losses, depth_error = _step_losses(
            encoder, renderer, box, margin, batch, rays, generator
        )
        depth_errors.append(depth_error)
        return out_losses

    def log(step, out_losses):
        logger.info(
            "step %d loss %.4f (rgb %.4f, depth %.4f m, sdf %.4f, free %.4f, eik %.4f) inv_s %.0f",
            step,
            float(out_losses["loss"].detach()),
            *(
                float(out_losses[k].detach())
                for k in ("loss_rgb", "loss_depth", "loss_sdf", "loss_free_space")
            ),
            float(out_losses["loss_eikonal"].detach()),
            float(out_losses["inv_s"]),
        )

    losses = pretraining_loop(
        buffer.sample, step_losses, optimizer, scheduler, steps=steps, log_every=log_every, log=log
    )
    info = {
        **dataset_record(root, meta),
        "steps": steps,
        "batch_size": batch_size,
        "rays": rays,
        "lr": lr,
        "seed": seed,
        "bounds": box_list,
        "margin": margin,
        "first_loss": losses[0] if losses else None,
        "final_loss": losses[-1] if losses else None,
        "first_depth_error": depth_errors[0] if depth_errors else None,
        "final_depth_error": depth_errors[-1] if depth_errors else None,
        "seconds": round(time.monotonic() - start, 1),
    }
    save_encoder_checkpoint(out, encoder, config=config, pretraining=info)
    return {**info, "losses": losses, "depth_errors": depth_errors}


def _step_losses(encoder, renderer, box, margin, batch, rays, generator):
    points = batch.get(POINT_CLOUD_KEY)[:, 0]  # [B, N, 3] world frame, metres
    voxels = encoder.encode_voxels(points)
    centres = voxels.origin[voxels.indices[:, 0]] + (voxels.indices[:, 1:] + 0.5) * (
        encoder.voxel_size
    )
    volume = renderer.volume(voxels.features, centres, voxels.indices[:, 0], points.shape[0])
    ray_batch = sample_rays(
        batch.get(RGB_KEY)[:, 0],
        batch.get(DEPTH_KEY)[:, 0],
        batch.get(INTRINSICS_KEY)[:, 0],
        batch.get(EXTRINSICS_KEY)[:, 0],
        box,
        rays,
        margin=margin,
        generator=generator,
    )
    out = renderer.losses(volume, ray_batch, generator)
    return out, float(out["loss_depth"].detach())


def save_encoder_checkpoint(
    path: str | os.PathLike, encoder: SpUNetEncoder, *, config: str, pretraining: dict
) -> Path:
    """Writes the encoder checkpoint atomically (temporary file, fsync, rename)."""
    state = {
        "format": ENCODER_FORMAT,
        "version": ENCODER_VERSION,
        "encoder_config": _config_of(encoder, config),
        "encoder": {
            k: v for k, v in encoder.state_dict().items() if not k.endswith("_extra_state")
        },
        "pretraining": pretraining,
    }
    return save_atomic(Path(path), state)


def _config_of(encoder: SpUNetEncoder, config: str | None = None) -> dict:
    cfg = {
        "channels": list(encoder.unet_channels),
        "layers": list(encoder.unet_layers),
        "voxel_size": encoder.voxel_size,
        "in_channels": encoder.in_channels,
        "out_dim": encoder.out_dim,
    }
    return cfg if config is None else {"config": config, **cfg}


def _find_encoder(target: nn.Module) -> SpUNetEncoder:
    return find_encoder(target, SpUNetEncoder, "SpUNet", "pc_ponderv2")


def load_pretrained_encoder(
    target: nn.Module, path: str | os.PathLike, *, state: dict | None = None
) -> SpUNetEncoder:
    """Loads a :func:`pretrain_ponderv2` checkpoint into the SpUNet of ``target``.

    Call it before creating the EMA copy and the optimizer of a training run. The
    encoder's pooled-feature projection keeps its own weights (it is not pretrained).

    Args:
        target: a ``pc_ponderv2`` policy (or any module holding one
            :class:`SpUNetEncoder`), or the encoder itself.
        path: the checkpoint.
        state: the checkpoint already read from ``path`` (by the generic
            :func:`dipole_trl.pretrain.load_pretrained_encoder`), so it is not read twice.

    Returns:
        the encoder, with ``pretrained_from = str(path)``.

    Raises:
        ValueError: not such a checkpoint, or its layout / voxel size / channels differ
            from the target's (the message names the field).
    """
    from dipole_trl.pretrain import check_encoder_checkpoint, read_encoder_checkpoint

    path = Path(path)
    if state is None:
        state = read_encoder_checkpoint(path, (ENCODER_FORMAT,), ENCODER_VERSION)
    else:
        state = check_encoder_checkpoint(state, path, (ENCODER_FORMAT,), ENCODER_VERSION)
    encoder = _find_encoder(target)
    cfg = state["encoder_config"]
    for field, want in _config_of(encoder).items():
        if cfg.get(field) != want:
            raise ValueError(
                f"{path}: encoder_config.{field} is {cfg.get(field)!r}, the target encoder has {want!r}"
            )
    weights = {k: v for k, v in state["encoder"].items() if not k.startswith("projection")}
    own = encoder.state_dict()
    encoder.load_state_dict(
        {
            **weights,
            **{k: v for k, v in own.items() if k.startswith("projection")},
            "_extra_state": {"pretrained_from": None},
        }
    )
    encoder.pretrained_from = str(path)
    return encoder


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.pretrain.ponderv2",
        description="Pretrain the pc_ponderv2 encoder by rendering a demonstration dataset's "
        "RGB-D frames (PonderV2's objective).",
    )
    parser.add_argument("dataset", help="demonstration dataset directory (point clouds, RGB-D)")
    parser.add_argument("--out", required=True, help="encoder checkpoint to write")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--rays", type=int, default=512, help="rays per frame")
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument(
        "--config",
        choices=sorted(SPUNET_CONFIGS),
        default="ponderv2",
        help="SpUNet size: PonderV2's (paper) or the CPU preset's",
    )
    parser.add_argument("--voxel-size", type=float, default=0.005)
    parser.add_argument("--resolution", type=int, default=32, help="feature volume cells per axis")
    args = parse_command(parser, argv)
    summary = pretrain_ponderv2(
        args.dataset,
        out=args.out,
        steps=args.steps,
        batch_size=args.batch_size,
        rays=args.rays,
        lr=args.lr,
        config=args.config,
        voxel_size=args.voxel_size,
        renderer_kwargs={"resolution": args.resolution},
        seed=args.seed,
    )
    write_summary(args.out, summary, ("losses", "depth_errors"))


if __name__ == "__main__":
    main()
