"""Training helpers with the paper's settings (Table S1): EMA, AdamW, cosine warmup.

* EMA of the whole policy with decay ``min(1 - (1 + step) ** -0.75, 0.9999)``
  (Diffusion Policy's ``EMAModel`` with power 0.75); the EMA copy is the one evaluated.
* AdamW, lr 1e-4, betas (0.95, 0.999), weight decay 1e-6; torch's fused kernel by default
  (:func:`make_optimizer`, ``fused=None``).
* Cosine learning-rate schedule with 500 linear warmup steps, to zero at the last step.
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torch import nn

from dipole_trl.keys import ACTION_PAD_KEY

__all__ = [
    "EMA",
    "PRECISIONS",
    "accumulate_backward",
    "autocast_dtype",
    "ema_decay",
    "encoder_grad_norms",
    "make_logger",
    "make_optimizer",
    "make_lr_scheduler",
]


def ema_decay(step: int, *, power: float = 0.75, max_decay: float = 0.9999) -> float:
    """``min(1 - (1 + step) ** -power, max_decay)``: 0 at step 0, then rising to the cap."""
    return min(1.0 - (1.0 + step) ** -power, max_decay)


class EMA(nn.Module):
    """An exponential moving average of a module's parameters and floating buffers.

    ``ema.module`` is a frozen deep copy in eval mode; its buffers (normalization
    statistics) are copied from the model at each update.

    Args:
        model: the module to track.

    Keyword Args:
        power: decay power (0.75).
        max_decay: decay cap (0.9999).

    Attributes:
        step: number of updates done; the next one uses ``ema_decay(step)``.

    Examples:
        >>> import torch
        >>> net = torch.nn.Linear(2, 2)
        >>> ema = EMA(net)
        >>> with torch.no_grad():
        ...     _ = net.weight.add_(1.0)
        >>> ema.update(net)  # first update: decay 0, the EMA equals the model
        >>> torch.equal(ema.module.weight, net.weight)
        True
    """

    def __init__(self, model: nn.Module, *, power: float = 0.75, max_decay: float = 0.9999) -> None:
        super().__init__()
        self.module = copy.deepcopy(model).eval().requires_grad_(False)
        self.power = power
        self.max_decay = max_decay
        self.step = 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        decay = ema_decay(self.step, power=self.power, max_decay=self.max_decay)
        ema_params = list(self.module.parameters())
        params = [p.detach() for p in model.parameters()]
        if len(ema_params) != len(params):
            raise ValueError(
                f"EMA.update: model has {len(params)} parameters, the EMA copy {len(ema_params)}"
            )
        torch._foreach_lerp_(ema_params, params, 1.0 - decay)
        # Buffers are statistics (normalizers, the noise schedule), not learned: copy them.
        buffers = list(self.module.buffers())
        if buffers:
            torch._foreach_copy_(buffers, list(model.buffers()))
        self.step += 1

    def get_extra_state(self) -> dict:
        return {"step": self.step}

    def set_extra_state(self, state: dict) -> None:
        self.step = int(state["step"])

    def forward(self, *args, **kwargs):
        return self.module(*args, **kwargs)


def make_optimizer(
    model: nn.Module,
    *,
    lr: float = 1e-4,
    betas: tuple[float, float] = (0.95, 0.999),
    weight_decay: float = 1e-6,
    module_lr: dict[str, float] | None = None,
    fused: bool | None = None,
) -> torch.optim.AdamW:
    """AdamW over all trainable parameters with the paper's settings.

    Keyword Args:
        lr, betas, weight_decay: AdamW's (paper: 1e-4, (0.95, 0.999), 1e-6).
        module_lr: a learning rate per submodule, by its name in ``model``
            (``{"obs_encoder.rgb_encoder": 1e-4}``); one parameter group each, the rest
            at ``lr``. A schedule scales every group by the same factor.
        fused: torch's fused AdamW kernel (one pass over all parameters per step, the same
            update as the per-parameter loop to float rounding). ``None``: fused where every
            parameter is a float tensor on the CPU or a CUDA device.

    Examples:
        >>> import torch
        >>> net = torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.Linear(2, 2))
        >>> opt = make_optimizer(net, lr=1e-3, module_lr={"1": 1e-4})
        >>> [(len(g["params"]), g["lr"]) for g in opt.param_groups]
        [(2, 0.001), (2, 0.0001)]
    """
    module_lr = dict(module_lr or {})
    names = dict(model.named_modules())
    unknown = sorted(set(module_lr) - set(names))
    if unknown:
        raise ValueError(
            f"make_optimizer: module_lr names {unknown} are not submodules of the model"
        )
    groups = [{"params": [], "lr": lr}] + [{"params": [], "lr": v} for v in module_lr.values()]
    group_of = {id(p): i + 1 for i, n in enumerate(module_lr) for p in names[n].parameters()}
    for p in model.parameters():
        if p.requires_grad:
            groups[group_of.get(id(p), 0)]["params"].append(p)
    params = [p for g in groups for p in g["params"]]
    if fused is None:
        fused = all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in params)
    return torch.optim.AdamW(
        [g for g in groups if g["params"]],
        lr=lr,
        betas=betas,
        weight_decay=weight_decay,
        fused=fused,
    )


def make_lr_scheduler(
    optimizer: torch.optim.Optimizer, *, num_training_steps: int, num_warmup_steps: int = 500
) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warmup over ``num_warmup_steps``, then a half cosine to 0 at ``num_training_steps``.

    The schedule of ``diffusers.get_cosine_schedule_with_warmup`` that Diffusion Policy uses.
    """

    def factor(step: int) -> float:
        if step < num_warmup_steps:
            return step / max(1, num_warmup_steps)
        progress = (step - num_warmup_steps) / max(1, num_training_steps - num_warmup_steps)
        return max(0.0, 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress))))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def encoder_grad_norms(policy: nn.Module) -> dict[str, float]:
    """L2 norm of the gradient reaching each part of a DIPOLE policy (paper Eq. 1).

    The modality-collapse diagnostic: with collapse, the norm of the dominated encoder
    falls towards 0 while the other's stays up. Call between ``backward`` and the
    optimizer step. Parts that the policy lacks are left out.

    Returns:
        ``{"rgb_encoder": ..., "point_encoder": ..., "proprio_encoder": ..., "fusion": ..., "unet": ...}``
    """
    encoder = policy.obs_encoder
    parts = {
        "rgb_encoder": encoder.rgb_encoder,
        "point_encoder": encoder.point_encoder,
        "proprio_encoder": encoder.proprio_encoder,
        "fusion": encoder.fusion,
        "unet": policy.unet,
    }
    norms = {}
    for name, module in parts.items():
        if module is None:
            continue
        grads = [p.grad for p in module.parameters() if p.grad is not None]
        norms[name] = (
            float(torch.linalg.vector_norm(torch.stack([g.norm() for g in grads])))
            if grads
            else 0.0
        )
    return norms


PRECISIONS = ("fp32", "bf16", "auto")


def accumulate_backward(
    loss_fn: Callable[[TensorDictBase], torch.Tensor],
    batch: TensorDictBase,
    micro_batches: int = 1,
    *,
    pad_key=ACTION_PAD_KEY,
    no_sync: Callable[[], contextlib.AbstractContextManager] | None = None,
) -> torch.Tensor:
    """Backward of ``batch``'s mean loss through ``micro_batches`` equal micro-batches.

    Gradient accumulation: each micro-batch of ``B / N`` samples runs forward and backward
    alone (activations of ``B / N`` samples at a time), its mean loss weighted by its share
    of the batch's valid action entries (``~batch[pad_key]``; of its samples when the key
    is absent), so that the accumulated gradient is the gradient of the whole batch's
    masked mean: one update of ``B``, to float rounding. What is drawn per batch rather
    than per sample (a ``dropout_granularity="batch"`` mask) is drawn per micro-batch.

    Args:
        loss_fn: ``batch -> scalar loss`` (a mean over the batch's valid entries).
        batch: ``[B, ...]``, ``B`` divisible by ``micro_batches``.
        micro_batches: ``N``; 1 is a plain ``loss_fn(batch).backward()``.

    Keyword Args:
        pad_key: the padding mask weighting the micro-batches.
        no_sync: a context manager factory (``DistributedDataParallel.no_sync``) entered
            for every micro-batch but the last, so that DDP all-reduces once per update.

    Returns:
        the batch's loss (detached), as ``loss_fn(batch)`` would give it.

    Examples:
        >>> from tensordict import TensorDict
        >>> w = torch.ones(2, requires_grad=True)
        >>> batch = TensorDict({"x": torch.arange(8.0).reshape(4, 2)}, [4])
        >>> loss = accumulate_backward(lambda b: (b["x"] * w).sum(-1).mean(), batch, 2)
        >>> loss.item(), w.grad.tolist()
        (7.0, [3.0, 4.0])
    """
    size = batch.shape[0]
    if micro_batches < 1 or size % micro_batches:
        raise ValueError(
            f"micro_batches: got {micro_batches} for a batch of {size}, expected a divisor "
            "of the batch size (--grad-accum divides the per-rank batch)"
        )
    if micro_batches == 1:
        loss = loss_fn(batch)
        loss.backward()
        return loss.detach()
    chunks = batch.split(size // micro_batches)
    pad = batch.get(pad_key, None)
    if pad is not None:
        valid = [(~chunk.get(pad_key)).sum() for chunk in chunks]  # tensors: no host sync
        total = (~pad).sum()
        weights = [v / total for v in valid]
    else:
        weights = [1.0 / micro_batches] * micro_batches
    loss = 0.0
    for i, (chunk, weight) in enumerate(zip(chunks, weights)):
        last = i == micro_batches - 1
        with no_sync() if (no_sync is not None and not last) else contextlib.nullcontext():
            part = loss_fn(chunk) * weight
            part.backward()
        loss = loss + part.detach()
    return loss


def autocast_dtype(precision: str, device: torch.device | str) -> torch.dtype | None:
    """The dtype to autocast the training forward pass to, or ``None`` for plain fp32.

    Args:
        precision: ``"fp32"``, ``"bf16"`` or ``"auto"``: bf16 where ``device`` computes
            in bf16 natively (a CUDA GPU that supports bf16; a CPU with AMX tiles or the
            AVX-512 BF16 instructions), fp32 elsewhere, where bf16 would run slower.
        device: the training device.

    Examples:
        >>> autocast_dtype("fp32", "cpu") is None
        True
        >>> autocast_dtype("bf16", "cpu")
        torch.bfloat16
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision: got {precision!r}, expected one of {PRECISIONS}")
    device = torch.device(device)
    if precision == "auto":
        if device.type == "cuda":
            fast = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
        else:  # torch has no public query for these; without the private ones, fp32
            fast = any(
                bool(getattr(torch.cpu, query, lambda: False)())
                for query in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
            )
        precision = "bf16" if fast else "fp32"
    return torch.bfloat16 if precision == "bf16" else None


def make_logger(kind: str, log_dir: str | Path, *, name: str = "train", online: bool = False):
    """A TorchRL logger: ``"csv"`` (``log_dir/train/scalars/*.csv``) or ``"wandb"`` (offline
    unless ``online``; needs the ``wandb`` extra)."""
    from torchrl.record.loggers import CSVLogger, WandbLogger

    if kind == "csv":
        return CSVLogger(exp_name="train", log_dir=str(log_dir))
    if kind != "wandb":
        raise ValueError(f"logger: got {kind!r}, expected 'csv' or 'wandb'")
    try:
        import wandb  # noqa: F401
    except ImportError as err:
        raise ImportError("the wandb logger needs wandb: pip install -e '.[wandb]'") from err
    return WandbLogger(
        exp_name=name, offline=not online, save_dir=str(log_dir), project="dipole_trl"
    )
