"""Where and how a run computes: its device, memory layout and the versions it ran with.

:func:`resolve_device` turns ``"auto"`` into CUDA when it is available (the rank's GPU
under DDP) and the CPU otherwise; :func:`resolve_memory_format` picks the ResNet's image
layout per device; :func:`runtime_info` is what a run prints at its start and stores in
its ``config.json`` (device, card, precision, torch / CUDA versions). Pure torch: the GPU
benchmark imports it on a machine without the simulator.

Examples:
    >>> from dipole_trl.runtime import resolve_device, resolve_memory_format
    >>> resolve_device("cpu")
    device(type='cpu')
    >>> resolve_memory_format("auto", "cpu")
    torch.channels_last
"""

from __future__ import annotations

import platform
from typing import Any

import torch
from torch import nn

__all__ = [
    "MEMORY_FORMATS",
    "available_memory_gb",
    "gather_ranks",
    "resolve_device",
    "resolve_memory_format",
    "runtime_info",
    "set_memory_format",
]

#: ``--memory-format`` names and the layouts they stand for (``"auto"``: per device).
MEMORY_FORMATS = {"channels_last": torch.channels_last, "contiguous": torch.contiguous_format}


def resolve_device(device: str | torch.device = "auto", *, local_rank: int = 0) -> torch.device:
    """The device a run trains on.

    Args:
        device: ``"auto"`` (CUDA when ``torch.cuda.is_available()``, else the CPU),
            ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.

    Keyword Args:
        local_rank: a DDP rank's index on its machine: ``"auto"`` / ``"cuda"`` give it
            ``cuda:local_rank``.

    Raises:
        ValueError: CUDA asked for where none is available, or a string torch does not know.
    """
    name = str(device)
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        resolved = torch.device(name)
    except RuntimeError as err:
        raise ValueError(f"--device: got {device!r}, expected auto, cpu, cuda or cuda:N") from err
    if resolved.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"--device: got {device!r}, but torch sees no CUDA device here")
        if resolved.index is None:
            resolved = torch.device("cuda", local_rank)
    return resolved


def resolve_memory_format(name: str, device: str | torch.device) -> torch.memory_format:
    """``"auto"``: ``channels_last`` on the CPU (the faster step there, docs/performance.md),
    ``contiguous_format`` (NCHW) on CUDA, where GroupNorm runs NCHW in the pinned torch
    versions and channels-last images would be converted around every norm; otherwise
    the layout named (:data:`MEMORY_FORMATS`)."""
    if name == "auto":
        return torch.channels_last if torch.device(device).type == "cpu" else torch.contiguous_format
    if name not in MEMORY_FORMATS:
        raise ValueError(
            f"--memory-format: got {name!r}, expected auto or one of {sorted(MEMORY_FORMATS)}"
        )
    return MEMORY_FORMATS[name]


def set_memory_format(module: nn.Module, memory_format: torch.memory_format) -> nn.Module:
    """Lays out every image encoder of ``module`` that has a ``set_memory_format`` (the
    ResNet-18) in ``memory_format``; others are left as they are."""
    for sub in module.modules():
        if sub is not module and callable(getattr(sub, "set_memory_format", None)):
            sub.set_memory_format(memory_format)
    return module


def runtime_info(
    device: torch.device,
    amp_dtype: torch.dtype | None,
    memory_format: torch.memory_format,
    world: int = 1,
) -> dict[str, Any]:
    """What a run computes with: device and card, precision, layout, ranks and versions."""
    cuda = device.type == "cuda"
    return {
        "device": str(device),
        "card": torch.cuda.get_device_name(device) if cuda else platform.processor() or None,
        "precision": "bf16" if amp_dtype is not None else "fp32",
        "memory_format": "channels_last" if memory_format == torch.channels_last else "contiguous",
        "ranks": world,
        "torch": str(torch.__version__),  # a TorchVersion would not load with weights_only
        "cuda": str(torch.version.cuda) if cuda else None,
        "cudnn_benchmark": bool(torch.backends.cudnn.benchmark) if cuda else None,
        "float32_matmul_precision": torch.get_float32_matmul_precision(),
    }


def gather_ranks(obj: Any, world: int) -> Any:
    """Every rank's ``obj`` (a list, in rank order) under DDP; ``obj`` itself in one process.

    Under DDP a collective: every rank calls it (``torch.distributed.all_gather_object``).
    """
    if world == 1:
        return obj
    gathered = [None] * world
    torch.distributed.all_gather_object(gathered, obj)
    return gathered


def available_memory_gb(meminfo: str = "/proc/meminfo") -> float | None:
    """The memory a new allocation can get now, in GB (Linux's ``MemAvailable``), or
    ``None`` where the system does not say.

    Examples:
        >>> available = available_memory_gb()
        >>> available is None or available > 0
        True
    """
    try:
        with open(meminfo) as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1e6  # kB
    except (OSError, ValueError, IndexError):
        pass
    return None
