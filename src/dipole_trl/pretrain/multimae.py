"""In-domain MultiMAE pretraining on a demonstration dataset's RGB-D frames.

Usage::

    python -m dipole_trl.pretrain.multimae DATASET_DIR --out CKPT [--steps 2000] \\
        [--batch-size 64] [--lr 1.5e-4] [--config base|cpu] [--seed 42] [--max-depth 3.0]

No MultiMAE weights can be downloaded in this project's environments, so the
``rgbd_multimae`` baseline either trains from scratch or starts from an encoder pretrained
here with :class:`~dipole_trl.modules.multimae.MultiMAEPretrainer` (masked cross-modal
reconstruction, see that module) on every frame of the dataset (``("observation",
"rgb")`` and ``("observation", "depth")``, read through the dataset's memmap storage).
The checkpoint is one ``torch.save`` file of plain containers (loads with
``weights_only=True``), written to a temporary name, flushed and renamed::

    format   "dipole_trl.multimae_encoder"     version  1
    encoder_config  {"config": "base" | "cpu", "image_size": int, "max_depth": float}
    encoder         the MultiMAEEncoder's state_dict
    pretraining     {"dataset", "task", "level", "benchmark_version", "steps", "batch_size", "lr", "seed", "visible_fraction",
                     "alpha", "decoder_dim", "decoder_depth", "first_loss", "final_loss",
                     "seconds"}

:func:`load_pretrained_encoder` puts it into a policy's (or a bare) MultiMAE encoder and
sets its ``pretrained_from`` to the checkpoint path, which the policy's own checkpoints
keep, so every result can say whether its encoder was pretrained. Decoders are not
saved: the policy uses only the encoder.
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
from dipole_trl.keys import DEPTH_KEY, RGB_KEY
from dipole_trl.modules.depth import DEFAULT_MAX_DEPTH, normalize_depth
from dipole_trl.modules.multimae import MultiMAEEncoder, MultiMAEPretrainer
from dipole_trl.pretrain import find_encoder
from dipole_trl.pretrain.loop import dataset_record, parse_command, pretraining_loop, write_summary
from dipole_trl.optim import make_lr_scheduler

__all__ = [
    "ENCODER_FORMAT",
    "ENCODER_VERSION",
    "pretrain_multimae",
    "save_encoder_checkpoint",
    "load_pretrained_encoder",
    "main",
]

logger = logging.getLogger(__name__)

ENCODER_FORMAT = "dipole_trl.multimae_encoder"
ENCODER_VERSION = 1


def pretrain_multimae(
    dataset: str | os.PathLike,
    *,
    out: str | os.PathLike,
    steps: int = 2000,
    batch_size: int = 64,
    lr: float = 1.5e-4,
    weight_decay: float = 0.05,
    config: str = "base",
    max_depth: float = DEFAULT_MAX_DEPTH,
    visible_fraction: float = 0.25,
    alpha: float = 1.0,
    decoder_dim: int = 256,
    decoder_depth: int = 2,
    seed: int = 42,
    log_every: int = 50,
) -> dict[str, Any]:
    """Pretrains a :class:`MultiMAEEncoder` on the RGB-D frames of ``dataset``; writes ``out``.

    The image size is the dataset's. AdamW (betas 0.9 / 0.95, as in MAE), 5 % linear
    warmup then cosine decay to 0.

    Returns:
        the checkpoint's ``pretraining`` dict plus ``"losses"`` (every step's total loss).

    Raises:
        KeyError: the dataset lacks the RGB or depth key.
    """
    torch.manual_seed(seed)
    root = Path(dataset)
    meta = read_metadata(root)
    buffer = load_demonstrations(
        root,
        horizon=1,
        obs_keys=[RGB_KEY, DEPTH_KEY],
        batch_size=batch_size,
        with_replacement=True,
        seed=seed,
    )
    image_size = int(buffer[0][RGB_KEY].shape[-1])
    encoder = MultiMAEEncoder(image_size, config=config)
    model = MultiMAEPretrainer(
        encoder,
        visible_fraction=visible_fraction,
        alpha=alpha,
        decoder_dim=decoder_dim,
        decoder_depth=decoder_depth,
    )
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=lr, betas=(0.9, 0.95), weight_decay=weight_decay
    )
    scheduler = make_lr_scheduler(
        optimizer, num_training_steps=steps, num_warmup_steps=max(1, steps // 20)
    )
    start = time.monotonic()
    model.train()

    def step_losses(batch):
        rgb = batch.get(RGB_KEY)[:, 0].to(torch.float32) * (2.0 / 255.0) - 1.0  # [B, 3, H, W]
        depth = normalize_depth(batch.get(DEPTH_KEY)[:, 0], max_depth=max_depth)[:, None]
        return model(rgb, depth)

    def log(step, out_losses):
        logger.info(
            "step %d loss %.4f (rgb %.4f, depth %.4f)",
            step,
            float(out_losses["loss"].detach()),
            float(out_losses["loss_rgb"].detach()),
            float(out_losses["loss_depth"].detach()),
        )

    losses = pretraining_loop(
        buffer.sample, step_losses, optimizer, scheduler, steps=steps, log_every=log_every, log=log
    )
    info = {
        **dataset_record(root, meta),
        "steps": steps,
        "batch_size": batch_size,
        "lr": lr,
        "seed": seed,
        "visible_fraction": visible_fraction,
        "alpha": alpha,
        "decoder_dim": decoder_dim,
        "decoder_depth": decoder_depth,
        "first_loss": losses[0] if losses else None,
        "final_loss": losses[-1] if losses else None,
        "seconds": round(time.monotonic() - start, 1),
    }
    save_encoder_checkpoint(out, encoder, max_depth=max_depth, pretraining=info)
    return {**info, "losses": losses}


def save_encoder_checkpoint(
    path: str | os.PathLike, encoder: MultiMAEEncoder, *, max_depth: float, pretraining: dict
) -> Path:
    """Writes the encoder checkpoint atomically (temporary file, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {
        "format": ENCODER_FORMAT,
        "version": ENCODER_VERSION,
        "encoder_config": {
            "config": encoder.config,
            "image_size": encoder.image_size,
            "max_depth": float(max_depth),
        },
        "encoder": {
            k: v for k, v in encoder.state_dict().items() if not k.endswith("_extra_state")
        },
        "pretraining": pretraining,
    }
    return save_atomic(path, state)


def _find_encoder(target: nn.Module) -> MultiMAEEncoder:
    return find_encoder(target, MultiMAEEncoder, "MultiMAE", "rgbd_multimae")


def load_pretrained_encoder(
    target: nn.Module, path: str | os.PathLike, *, state: dict | None = None
) -> MultiMAEEncoder:
    """Loads a :func:`pretrain_multimae` checkpoint into the MultiMAE encoder of ``target``.

    Call it before creating the EMA copy and the optimizer of a training run.

    Args:
        target: an ``rgbd_multimae`` policy (or any module holding one
            :class:`MultiMAEEncoder`), or the encoder itself.
        path: the checkpoint.
        state: the checkpoint already read from ``path`` (by the generic
            :func:`dipole_trl.pretrain.load_pretrained_encoder`), so it is not read twice.

    Returns:
        the encoder, with ``pretrained_from = str(path)``.

    Raises:
        ValueError: not such a checkpoint, or its encoder config / image size / depth
            range differ from the target's (the message names the field).
    """
    from dipole_trl.pretrain import check_encoder_checkpoint, read_encoder_checkpoint

    path = Path(path)
    if state is None:
        state = read_encoder_checkpoint(path, (ENCODER_FORMAT,), ENCODER_VERSION)
    else:
        state = check_encoder_checkpoint(state, path, (ENCODER_FORMAT,), ENCODER_VERSION)
    encoder = _find_encoder(target)
    cfg = state["encoder_config"]
    expected = {"config": encoder.config, "image_size": encoder.image_size}
    normalizer = getattr(getattr(target, "obs_encoder", None), "depth_normalizer", None)
    if normalizer is not None:
        expected["max_depth"] = normalizer.max_depth
    for field, want in expected.items():
        if cfg.get(field) != want:
            raise ValueError(
                f"{path}: encoder_config.{field} is {cfg.get(field)!r}, the target encoder has {want!r}"
            )
    encoder.load_state_dict({**state["encoder"], "_extra_state": {"pretrained_from": None}})
    encoder.pretrained_from = str(path)
    return encoder


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.pretrain.multimae",
        description="Pretrain the rgbd_multimae encoder on a demonstration dataset's RGB-D frames.",
    )
    parser.add_argument("dataset", help="demonstration dataset directory (with rgb and depth)")
    parser.add_argument("--out", required=True, help="encoder checkpoint to write")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--lr", type=float, default=1.5e-4)
    parser.add_argument(
        "--config",
        choices=["base", "cpu"],
        default="base",
        help="encoder size: ViT-B/16 (paper) or the CPU preset's",
    )
    parser.add_argument("--max-depth", type=float, default=DEFAULT_MAX_DEPTH)
    parser.add_argument("--visible-fraction", type=float, default=0.25)
    parser.add_argument("--decoder-dim", type=int, default=256)
    parser.add_argument("--decoder-depth", type=int, default=2)
    args = parse_command(parser, argv)
    summary = pretrain_multimae(
        args.dataset,
        out=args.out,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        config=args.config,
        max_depth=args.max_depth,
        visible_fraction=args.visible_fraction,
        decoder_dim=args.decoder_dim,
        decoder_depth=args.decoder_depth,
        seed=args.seed,
    )
    write_summary(args.out, summary, ("losses",))


if __name__ == "__main__":
    main()
