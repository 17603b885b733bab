"""Metric depth -> a bounded network input, with invalid pixels made harmless.

The RGB-D baselines (``rgbd_resnet18``, ``rgbd_vit``, ``rgbd_multimae``) read the
depth map ``("observation", "depth")`` that the benchmark envs and the stored
demonstrations carry at the image size (metres along the optical axis, see
:mod:`dipole_trl.keys`). A real sensor (and a renderer looking at the sky) returns
holes: 0, NaN, +-inf, or values beyond its range. The convention here:

=========================================  ==============================================
valid depth ``0 < d <= max_depth``         ``2 * d / max_depth - 1``, in ``(-1, 1]``
``d > max_depth`` (finite)                 ``+1`` (clamped to the far end of the range)
``d <= 0``, NaN, ``+-inf``                 ``invalid_value`` (default ``+1``: "nothing seen
                                           within range", the far end)
=========================================  ==============================================

So the depth channel lives in ``[-1, 1]`` like the RGB channels (``uint8 / 127.5 - 1``),
and no NaN or inf ever reaches a network. ``max_depth = 3.0`` m covers the benchmark's
scenes (measured: 0.70 - 2.86 m on ``close_box`` L1 at 32 px, the far wall included).

Resizing: depth must be resized with the image by nearest-neighbour sampling (never
averaged across an object's edge), e.g. :class:`dipole_trl.transforms.ImageResize` with
``interpolation="nearest"`` on the depth key. Normalize after resizing. A random crop
must use the RGB's window for the depth too: the policy's ``crop_size``
(:class:`~dipole_trl.modules.crop.ImageCrop`) does; :class:`~dipole_trl.transforms.RandomCrop`
draws a window per key.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["DEFAULT_MAX_DEPTH", "normalize_depth", "DepthNormalizer"]

DEFAULT_MAX_DEPTH = 3.0
"""Metres mapped to ``+1``; every scene of the benchmark lies within it."""


def normalize_depth(
    depth: torch.Tensor, *, max_depth: float = DEFAULT_MAX_DEPTH, invalid_value: float = 1.0
) -> torch.Tensor:
    """Metric depth ``[*, H, W]`` (metres) -> float32 ``[*, H, W]`` in ``[-1, 1]``.

    Args:
        depth: depth in metres, any float dtype and shape.

    Keyword Args:
        max_depth: the far end of the range (metres), mapped to ``+1``.
        invalid_value: what 0, negative, NaN and infinite pixels become (in ``[-1, 1]``).

    Returns:
        A float32 tensor of the same shape, finite everywhere.

    Examples:
        >>> import torch
        >>> normalize_depth(torch.tensor([0.0, 1.5, 3.0, 4.5, float("nan"), float("inf")]))
        tensor([1., 0., 1., 1., 1., 1.])
    """
    if not max_depth > 0:
        raise ValueError(f"normalize_depth: max_depth must be > 0 metres, got {max_depth}")
    if not -1.0 <= invalid_value <= 1.0:
        raise ValueError(f"normalize_depth: invalid_value must be in [-1, 1], got {invalid_value}")
    if not torch.is_floating_point(depth):
        raise TypeError(
            f"normalize_depth: depth must be a float tensor in metres, got {depth.dtype}"
        )
    depth = depth.to(torch.float32)
    valid = torch.isfinite(depth) & (depth > 0)
    scaled = (depth.clamp(max=max_depth) * (2.0 / max_depth) - 1.0).clamp(-1.0, 1.0)
    return torch.where(valid, scaled, torch.full_like(depth, invalid_value))


class DepthNormalizer(nn.Module):
    """:func:`normalize_depth` as a module (no parameters): ``[*, H, W]`` -> ``[*, H, W]``.

    Keyword Args:
        max_depth: metres mapped to ``+1`` (default 3.0).
        invalid_value: value of 0 / NaN / inf pixels (default ``+1``, the far end).

    Examples:
        >>> import torch
        >>> DepthNormalizer(max_depth=2.0)(torch.tensor([[1.0, 0.0]]))
        tensor([[0., 1.]])
    """

    def __init__(self, *, max_depth: float = DEFAULT_MAX_DEPTH, invalid_value: float = 1.0) -> None:
        super().__init__()
        normalize_depth(torch.ones(1), max_depth=max_depth, invalid_value=invalid_value)  # checks
        self.max_depth = float(max_depth)
        self.invalid_value = float(invalid_value)

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        return normalize_depth(depth, max_depth=self.max_depth, invalid_value=self.invalid_value)

    def extra_repr(self) -> str:
        return f"max_depth={self.max_depth}, invalid_value={self.invalid_value}"
