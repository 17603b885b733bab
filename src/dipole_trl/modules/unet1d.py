"""Conditional 1D temporal U-Net, the noise predictor of Diffusion Policy.

Architecture of Chi et al., "Diffusion Policy: Visuomotor Policy Learning via Action
Diffusion" (RSS 2023), ``ConditionalUnet1D`` with FiLM scale-and-bias conditioning:
every residual block receives ``cond = [step embedding, global condition]`` and applies
``scale * h + bias`` after its first convolution. With ``input_dim=9``,
``diffusion_step_embed_dim=128``, ``down_dims=(256, 512, 1024)``, ``kernel_size=5`` and
``n_groups=8`` it has ``62,993,545 + 14,336 * global_cond_dim`` parameters, exactly the
reference implementation's count.

Written here rather than imported: Diffusion Policy is not a pip package, and TorchRL
ships no temporal U-Net.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["ConditionalUnet1D", "SinusoidalPosEmb"]


class SinusoidalPosEmb(nn.Module):
    """Sinusoidal embedding of the diffusion step: ``[*B] -> [*B, dim]`` (sin then cos)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        scale = math.log(10000) / (half - 1)
        freqs = torch.exp(torch.arange(half, device=x.device) * -scale)
        angles = x.to(torch.float32)[..., None] * freqs
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length preserving."""

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int
    ) -> None:
        super().__init__(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM between them: ``scale * h + bias`` from the condition.

    ``cond_encoder`` is ``Mish -> Linear(cond_dim, 2 * out_channels)`` over
    ``cond = [step embedding, global condition]``, as in the reference; the U-Net
    computes the FiLM vector (:meth:`ConditionalUnet1D.condition_cache`) and passes it in.
    """

    def __init__(
        self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, n_groups: int
    ) -> None:
        super().__init__()
        self.block1 = Conv1dBlock(in_channels, out_channels, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.residual_conv = (
            nn.Conv1d(in_channels, out_channels, 1)
            if in_channels != out_channels
            else nn.Identity()
        )
        self.out_channels = out_channels

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """``x [B, C_in, T]``, ``film [B, 2 * C_out]`` -> ``[B, C_out, T]``."""
        h = self.block1(x)
        scale, bias = film.reshape(-1, 2, self.out_channels, 1).unbind(1)
        h = self.block2(scale * h + bias)
        return h + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """FiLM-conditioned 1D U-Net over the action horizon.

    The horizon is halved twice on the way down, so it must be divisible by 4 for the
    default three levels (``2 ** (len(down_dims) - 1)`` in general).

    Args:
        input_dim: action dimension ``Da``.
        global_cond_dim: size ``G`` of the global condition (``To`` x per-step condition).

    Keyword Args:
        diffusion_step_embed_dim: sinusoidal step embedding size (128 in DIPOLE).
        down_dims: channels per level (256, 512, 1024).
        kernel_size: temporal kernel (5).
        n_groups: GroupNorm groups (8).

    Shapes:
        sample: ``[B, T, Da]``; timestep: int ``[B]`` or a scalar; global_cond ``[B, G]``.
        returns: ``[B, T, Da]``.

    Examples:
        >>> import torch
        >>> unet = ConditionalUnet1D(9, 960, down_dims=(32, 64, 128))
        >>> unet(torch.randn(2, 8, 9), torch.tensor([3, 70]), torch.randn(2, 960)).shape
        torch.Size([2, 8, 9])
    """

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        *,
        diffusion_step_embed_dim: int = 128,
        down_dims: Sequence[int] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
    ) -> None:
        super().__init__()
        dsed = diffusion_step_embed_dim
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed), nn.Linear(dsed, 4 * dsed), nn.Mish(), nn.Linear(4 * dsed, dsed)
        )
        cond_dim = dsed + global_cond_dim
        dims = [input_dim, *down_dims]
        in_out = list(zip(dims[:-1], dims[1:]))

        def block(c_in: int, c_out: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(c_in, c_out, cond_dim, kernel_size, n_groups)

        self.down_modules = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(in_out):
            last = i == len(in_out) - 1
            self.down_modules.append(
                nn.ModuleList(
                    [
                        block(c_in, c_out),
                        block(c_out, c_out),
                        nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1),
                    ]
                )
            )
        self.mid_modules = nn.ModuleList([block(dims[-1], dims[-1]), block(dims[-1], dims[-1])])
        self.up_modules = nn.ModuleList()
        for c_in, c_out in reversed(in_out[1:]):
            self.up_modules.append(
                nn.ModuleList(
                    [
                        block(2 * c_out, c_in),
                        block(c_in, c_in),
                        nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
                    ]
                )
            )
        self.final_conv = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            nn.Conv1d(down_dims[0], input_dim, 1),
        )
        self.input_dim = input_dim
        self.global_cond_dim = global_cond_dim
        self.diffusion_step_embed_dim = dsed
        self.horizon_multiple = 2 ** (len(down_dims) - 1)

    def _blocks(self) -> list[ConditionalResidualBlock1D]:
        # in the order forward() visits them: down levels, middle, up levels
        return [m for m in self.modules() if isinstance(m, ConditionalResidualBlock1D)]

    def condition_cache(self, global_cond: torch.Tensor) -> list[torch.Tensor]:
        """The global condition's share of every block's FiLM vector, ``[B, 2 * C]`` each.

        Because ``Mish`` acts elementwise, ``Linear(Mish([e_t, g]))`` splits into
        ``W_t Mish(e_t) + (W_g Mish(g) + b)``; the second term does not depend on the
        diffusion step, so a sampler computes it once per chunk instead of once per
        denoising step (at batch 1 this skips 18% of the paper U-Net's weight reads).
        """
        g = nn.functional.mish(global_cond)
        dsed = self.diffusion_step_embed_dim
        return [
            nn.functional.linear(g, b.cond_encoder[1].weight[:, dsed:], b.cond_encoder[1].bias)
            for b in self._blocks()
        ]

    def forward(
        self,
        sample: torch.Tensor,
        timestep: torch.Tensor | int,
        global_cond: torch.Tensor | None = None,
        *,
        cond_cache: list[torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Predicts the noise; pass ``global_cond`` or its :meth:`condition_cache`."""
        if sample.shape[1] % self.horizon_multiple:
            raise ValueError(
                f"ConditionalUnet1D: horizon {sample.shape[1]} must be divisible by "
                f"{self.horizon_multiple}"
            )
        if cond_cache is None:
            if global_cond is None:
                raise ValueError("ConditionalUnet1D: pass global_cond or cond_cache")
            cond_cache = self.condition_cache(global_cond)
        timestep = torch.as_tensor(timestep, device=sample.device).expand(sample.shape[0])
        step = nn.functional.mish(self.diffusion_step_encoder(timestep))
        dsed = self.diffusion_step_embed_dim
        films = iter(
            [
                nn.functional.linear(step, b.cond_encoder[1].weight[:, :dsed]) + cached
                for b, cached in zip(self._blocks(), cond_cache)
            ]
        )
        x = sample.transpose(1, 2)
        skips = []
        for res1, res2, down in self.down_modules:
            x = res1(x, next(films))
            x = res2(x, next(films))
            skips.append(x)
            x = down(x)
        for res in self.mid_modules:
            x = res(x, next(films))
        for res1, res2, up in self.up_modules:
            x = torch.cat([x, skips.pop()], dim=1)
            x = res1(x, next(films))
            x = up(res2(x, next(films)))
        return self.final_conv(x).transpose(1, 2)
