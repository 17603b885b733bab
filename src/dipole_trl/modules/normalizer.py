"""Per-channel min/max normalization to ``[-1, 1]``, held in buffers.

The convention of Diffusion Policy and DP3 (``mode="limits"``): each channel of the
actions and of the proprioception is mapped affinely from ``[min, max]`` to
``[-1, 1]``; a channel whose range is below ``range_eps`` (a constant quaternion, say)
is only shifted so that its value maps to 0. Because the statistics are buffers they
are saved in the policy's ``state_dict`` and travel with every checkpoint.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["MinMaxNormalizer"]


class MinMaxNormalizer(nn.Module):
    """``y = scale * x + offset`` per channel; the identity until :meth:`set_stats`.

    Args:
        dim: number of channels (the last dimension of the data).

    Keyword Args:
        range_eps: below this range a channel is shifted, not scaled.

    Examples:
        >>> import torch
        >>> norm = MinMaxNormalizer(2)
        >>> norm.set_stats(torch.tensor([0.0, -1.0]), torch.tensor([10.0, 1.0]))
        >>> norm.normalize(torch.tensor([[0.0, 1.0], [10.0, -1.0]]))
        tensor([[-1.,  1.],
                [ 1., -1.]])
    """

    scale: torch.Tensor
    offset: torch.Tensor

    def __init__(self, dim: int, *, range_eps: float = 1e-4) -> None:
        super().__init__()
        self.register_buffer("scale", torch.ones(dim))
        self.register_buffer("offset", torch.zeros(dim))
        self.dim = dim
        self.range_eps = range_eps

    @torch.no_grad()
    def set_stats(self, low: torch.Tensor, high: torch.Tensor) -> None:
        """Sets the per-channel range ``[low, high]`` (each ``[dim]``) to map onto ``[-1, 1]``."""
        low = torch.as_tensor(low, dtype=torch.float32).reshape(-1)
        high = torch.as_tensor(high, dtype=torch.float32).reshape(-1)
        if low.shape != (self.dim,) or high.shape != (self.dim,):
            raise ValueError(
                f"MinMaxNormalizer: got min {list(low.shape)} and max {list(high.shape)}, "
                f"expected [{self.dim}] each"
            )
        if not (torch.isfinite(low).all() and torch.isfinite(high).all()) or (high < low).any():
            raise ValueError(
                f"MinMaxNormalizer: min/max must be finite with max >= min, got {low} / {high}"
            )
        span = high - low
        flat = span < self.range_eps
        scale = torch.where(flat, torch.ones_like(span), 2.0 / span.clamp_min(self.range_eps))
        offset = torch.where(flat, -low, -1.0 - scale * low)
        self.scale.copy_(scale)
        self.offset.copy_(offset)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.offset

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        return (y - self.offset) / self.scale

    def extra_repr(self) -> str:
        return f"dim={self.dim}"
