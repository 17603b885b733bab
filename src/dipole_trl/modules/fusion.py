"""Complementarity-aware fusion: modality dropout and shared-latent cross-attention.

DIPOLE's contribution (paper Sec. 3.2, Eq. 2, Appendix A and C): before fusion, the RGB
feature ``z_A`` and the point-cloud feature ``z_B`` are each masked with probability
``p = 0.2`` by independent Bernoulli draws, so that the diffusion loss has to be driven
down through each encoder on its own; the surviving features are projected to a shared
256-d space, tagged with a learned modality encoding, and exchanged by one
bidirectional 8-head cross-attention layer (RGB queries the point cloud, the point
cloud queries RGB); the two exchanged features are summed and added to the residual.

The ablations of the paper's Table 2 are built from the same pieces:

========================  ==============================================================
``dipole``                ``ModalityDropout(0.2)`` + ``SharedLatentCrossAttention``
``dipole_no_dropout``     ``ModalityDropout(0.0)`` + ``SharedLatentCrossAttention``
``dipole_no_residual``    ``ModalityDropout(0.2)`` + ``SharedLatentCrossAttention(residual=False)``
``dipole_concat``         ``ModalityDropout(0.2)`` + ``ConcatFusion``
``dipole_early_fusion``   no late fusion: coloured points ``[x, y, z, r, g, b]`` enter one
                          PointNet (see :mod:`dipole_trl.modules.condition`)
========================  ==============================================================

All fusion modules take ``z_rgb [*B, To, D_rgb]`` and ``z_pc [*B, To, D_pc]`` and
return one fused feature per observation step, ``[*B, To, out_dim]``.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

__all__ = ["ModalityDropout", "SharedLatentCrossAttention", "ConcatFusion"]


class ModalityDropout(nn.Module):
    """Independent Bernoulli masks on the RGB and point-cloud features (paper Eq. 2).

    ``z_rgb * m_A`` and ``z_pc * m_B`` with ``m_A, m_B ~ Bernoulli(1 - p)`` i.i.d.

    **Granularity.** The paper draws the masks "at each training step" (Eq. 2, App. A)
    and Algorithm 1 samples one pair per minibatch, so the default ``granularity="step"``
    draws one ``(m_A, m_B)`` per call, shared by the whole batch and all ``To``
    observation steps. ``granularity="sample"`` draws one pair per batch element
    (shared over its ``To`` steps), which gives lower-variance gradients.

    **Both masked.** With independent draws both features are zeroed with probability
    ``p**2`` (0.04 at ``p = 0.2``), and the paper keeps that case: the policy then
    conditions on proprioception alone. ``keep_one=True`` instead re-enables one of the
    two, chosen uniformly, whenever both draw zero (each modality is then masked with
    probability ``p - p**2 / 2``).

    In eval mode the module is the identity.

    Args:
        p: probability of masking each modality; 0 disables the dropout.

    Keyword Args:
        granularity: ``"step"`` (paper) or ``"sample"``.
        keep_one: never mask both modalities at once.
        generator: an optional ``torch.Generator`` for the draws (on the features' device).

    Examples:
        >>> import torch
        >>> drop = ModalityDropout(0.2).train()
        >>> z_rgb, z_pc = drop(torch.ones(16, 3, 512), torch.ones(16, 3, 128))
        >>> z_rgb.shape, z_pc.shape
        (torch.Size([16, 3, 512]), torch.Size([16, 3, 128]))
        >>> torch.equal(drop.eval()(torch.ones(2, 3, 8), torch.ones(2, 3, 4))[0], torch.ones(2, 3, 8))
        True
    """

    def __init__(
        self,
        p: float = 0.2,
        *,
        granularity: Literal["step", "sample"] = "step",
        keep_one: bool = False,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"ModalityDropout: p must be in [0, 1], got {p}")
        if granularity not in ("step", "sample"):
            raise ValueError(
                f"ModalityDropout: granularity must be 'step' or 'sample', got {granularity!r}"
            )
        self.p = float(p)
        self.granularity = granularity
        self.keep_one = keep_one
        self.generator = generator

    def extra_repr(self) -> str:
        return f"p={self.p}, granularity={self.granularity!r}, keep_one={self.keep_one}"

    def _draw(
        self, batch_shape: torch.Size, device: torch.device
    ) -> tuple[torch.Tensor, torch.Tensor]:
        shape = (2, *batch_shape) if self.granularity == "sample" else (2,)
        keep = torch.rand(shape, device=device, generator=self.generator) >= self.p
        if self.keep_one:
            both = ~(keep[0] | keep[1])
            pick_rgb = torch.rand(both.shape, device=device, generator=self.generator) < 0.5
            keep = torch.stack([keep[0] | (both & pick_rgb), keep[1] | (both & ~pick_rgb)])
        return keep[0], keep[1]

    def forward(self, z_rgb: torch.Tensor, z_pc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Masks ``z_rgb [*B, To, D_rgb]`` and ``z_pc [*B, To, D_pc]``; returns both."""
        if not self.training or self.p == 0.0:
            return z_rgb, z_pc
        keep_rgb, keep_pc = self._draw(z_rgb.shape[:-2], z_rgb.device)
        # [*B] -> [*B, 1, 1] so that a sample's mask covers all its observation steps.
        keep_rgb = keep_rgb.reshape(*keep_rgb.shape, 1, 1).to(z_rgb.dtype)
        keep_pc = keep_pc.reshape(*keep_pc.shape, 1, 1).to(z_pc.dtype)
        return z_rgb * keep_rgb, z_pc * keep_pc


class SharedLatentCrossAttention(nn.Module):
    """Shared-latent bidirectional cross-attention (paper Sec. 3.2, App. A).

    Each modality is projected to ``latent_dim`` and tagged with a learned modality
    encoding; the ``To`` RGB tokens of a sample attend to its ``To`` point-cloud tokens
    and the point-cloud tokens attend to the RGB tokens (one layer, ``num_heads`` heads,
    each direction with its own weights, queries and keys pre-normalized by a shared
    LayerNorm). With tokens ``x_A, x_B`` and exchanged features ``a_A = Attn(x_A, x_B)``,
    ``a_B = Attn(x_B, x_A)``::

        fused = (x_A + x_B) + (a_A + a_B)     residual=True  (DIPOLE)
        fused = a_A + a_B                      residual=False (ablation "w/o residual")

    A masked modality (zero feature) becomes its projection bias plus its modality
    encoding: a learned "absent" token.

    Args:
        rgb_dim: RGB feature size (512).
        pc_dim: point-cloud feature size (128).
        latent_dim: shared space (256).
        num_heads: attention heads (8).

    Keyword Args:
        residual: keep the residual path.

    Shapes:
        z_rgb ``[*B, To, rgb_dim]``, z_pc ``[*B, To, pc_dim]`` -> ``[*B, To, latent_dim]``.

    Examples:
        >>> import torch
        >>> fuse = SharedLatentCrossAttention()
        >>> fuse(torch.randn(2, 3, 512), torch.randn(2, 3, 128)).shape
        torch.Size([2, 3, 256])
    """

    def __init__(
        self,
        rgb_dim: int = 512,
        pc_dim: int = 128,
        latent_dim: int = 256,
        num_heads: int = 8,
        *,
        residual: bool = True,
    ) -> None:
        super().__init__()
        self.proj_rgb = nn.Linear(rgb_dim, latent_dim)
        self.proj_pc = nn.Linear(pc_dim, latent_dim)
        self.modality_encoding = nn.Parameter(torch.randn(2, latent_dim) * 0.02)
        self.norm = nn.LayerNorm(latent_dim)
        self.rgb_queries_pc = nn.MultiheadAttention(latent_dim, num_heads, batch_first=True)
        self.pc_queries_rgb = nn.MultiheadAttention(latent_dim, num_heads, batch_first=True)
        self.residual = residual
        self.out_dim = latent_dim

    def forward(self, z_rgb: torch.Tensor, z_pc: torch.Tensor) -> torch.Tensor:
        batch, steps = z_rgb.shape[:-2], z_rgb.shape[-2]
        x_rgb = (self.proj_rgb(z_rgb) + self.modality_encoding[0]).reshape(-1, steps, self.out_dim)
        x_pc = (self.proj_pc(z_pc) + self.modality_encoding[1]).reshape(-1, steps, self.out_dim)
        n_rgb, n_pc = self.norm(x_rgb), self.norm(x_pc)
        a_rgb, _ = self.rgb_queries_pc(n_rgb, n_pc, n_pc, need_weights=False)
        a_pc, _ = self.pc_queries_rgb(n_pc, n_rgb, n_rgb, need_weights=False)
        fused = a_rgb + a_pc
        if self.residual:
            fused = fused + x_rgb + x_pc
        return fused.reshape(*batch, steps, self.out_dim)


class ConcatFusion(nn.Module):
    """Ablation "attention -> concat": the two features concatenated, nothing learned.

    This is the late fusion of Diffusion Policy's multi-observation encoder; the
    modality dropout before it is kept.

    Shapes:
        z_rgb ``[*B, To, rgb_dim]``, z_pc ``[*B, To, pc_dim]`` -> ``[*B, To, rgb_dim + pc_dim]``.

    Examples:
        >>> import torch
        >>> ConcatFusion(512, 128)(torch.randn(2, 3, 512), torch.randn(2, 3, 128)).shape
        torch.Size([2, 3, 640])
    """

    def __init__(self, rgb_dim: int = 512, pc_dim: int = 128) -> None:
        super().__init__()
        self.out_dim = rgb_dim + pc_dim

    def forward(self, z_rgb: torch.Tensor, z_pc: torch.Tensor) -> torch.Tensor:
        return torch.cat([z_rgb, z_pc], dim=-1)
