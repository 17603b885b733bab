"""PonderV2's rendering decoder: a point-cloud encoder pretrained by rendering RGB-D images.

PonderV2 (Zhu et al., https://arxiv.org/abs/2310.08586) pretrains a 3D backbone by
differentiable volume rendering: the backbone's sparse voxel features are densified into
a 3D feature volume, a shallow dense 3D CNN fills it, and a neural field queried at points
along camera rays gives a signed distance (SDF) and a colour, which NeuS-style rendering
turns into colour and depth images compared with the real ones. Written from the paper's
description; no code of the PonderV2 or Pointcept repositories is used.

:class:`PonderV2Renderer` holds everything after the backbone:

1. **Volume.** The per-voxel features of :meth:`SpUNetEncoder.encode_voxels
   <dipole_trl.modules.spunet.SpUNetEncoder.encode_voxels>` are projected to
   ``volume_dim`` channels and average-pooled into a dense ``resolution^3`` grid over a
   fixed world box (the benchmark's workspace), then two 3x3x3 convolutions fill it.
2. **Field.** At a world point ``p``: the volume's trilinear feature at ``p`` and a
   positional encoding of ``p`` (4 frequencies) -> an MLP (two hidden layers of 64,
   ``Softplus(beta=100)`` as in NeuS) -> SDF (metres) and a 32-d geometry feature; the
   feature and the ray direction -> an MLP -> colour in ``[0, 1]``.
3. **Rendering.** NeuS's discrete opacity between consecutive samples,
   ``alpha_i = max((Phi(s_i) - Phi(s_{i+1})) / Phi(s_i), 0)`` with
   ``Phi(x) = sigmoid(inv_s * x)`` and a learned ``inv_s = exp(10 * variance)`` (NeuS's
   initial ``variance = 0.3``), weights ``w_i = alpha_i * prod_{j<i} (1 - alpha_j)``;
   colour ``sum w_i c_i`` and depth ``sum w_i z_i`` (``z``: depth along the optical axis,
   the unit of the depth image).
4. **Losses** (:meth:`PonderV2Renderer.losses`), on rays through valid pixels whose
   surface lies in the box: colour L1, depth L1 (metres), the near-surface SDF
   ``|s - (D - z)|`` for samples within ``truncation`` of the observed depth ``D``, a
   free-space hinge ``relu(truncation - s)`` for samples more than ``truncation`` in
   front of it, and the eikonal term ``(|grad s| - 1)^2`` with central differences.

Choices of this port (the issue asks for PonderV2's objective on the demonstrations; the
values of PonderV2's configuration are not reproduced here):

- one camera per frame (the benchmark's); no semantic-feature rendering (PonderV2
  distils CLIP features, whose weights cannot be downloaded here) and no input masking;
- the eikonal gradient by central differences (step ``eikonal_step``, like
  Neuralangelo's numerical gradients) rather than double back-propagation through the
  trilinear sampling;
- loss weights colour 1, depth 1, SDF 10, free space 10, eikonal 0.1; truncation 3 cm;
  each ray gets 32 stratified samples between its entry and exit of the box and 16
  samples drawn around the observed depth (``N(D, truncation)``), sorted together.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from dipole_trl.geometry import back_project

__all__ = ["PonderV2Renderer", "RayBatch", "sample_rays"]

_ALPHA_EPS = 1e-5


class RayBatch(NamedTuple):
    """Rays through the pixels of a batch of frames (:func:`sample_rays`)."""

    origin: torch.Tensor  # [B, R, 3] camera centres
    direction: torch.Tensor  # [B, R, 3] world step per metre of optical-axis depth
    depth: torch.Tensor  # [B, R] observed depth D (origin + D * direction: the surface)
    rgb: torch.Tensor  # [B, R, 3] observed colour in [0, 1]
    near: torch.Tensor  # [B, R] depth where the ray enters the box
    far: torch.Tensor  # [B, R] depth where it leaves it
    valid: torch.Tensor  # [B, R] bool: rays to supervise


def sample_rays(
    rgb: torch.Tensor,
    depth: torch.Tensor,
    intrinsics: torch.Tensor,
    extrinsics: torch.Tensor,
    bounds: torch.Tensor,
    num_rays: int,
    *,
    margin: float = 0.0,
    generator: torch.Generator | None = None,
) -> RayBatch:
    """Draws ``num_rays`` pixels per frame among those whose surface point lies in ``bounds``.

    Args:
        rgb: uint8 ``[B, 3, H, W]`` (or float in ``[0, 1]``).
        depth: ``[B, H, W]`` metres along the optical axis (invalid: 0, NaN, inf).
        intrinsics: ``[B, 3, 3]``; extrinsics: ``[B, 4, 4]`` camera-to-world (MuJoCo / OpenGL
            axes, as :func:`~dipole_trl.geometry.back_project`).
        bounds: ``[2, 3]`` the world box (low, high), metres.
        num_rays: rays per frame (drawn with replacement).

    Keyword Args:
        margin: metres added to every side of ``bounds`` for ``near`` / ``far``, so that a
            surface on the box's face (the table under the workspace) has samples behind it.

    Returns:
        a :class:`RayBatch`. A frame without any valid pixel gets ``valid`` all False.
    """
    b, h, w = depth.shape
    depth = depth.to(torch.float32)
    unit = back_project(torch.ones_like(depth), intrinsics, extrinsics)  # [B, H, W, 3] at z = 1
    origin = extrinsics[:, :3, 3].to(torch.float32)  # [B, 3]
    direction = (unit - origin[:, None, None]).reshape(b, h * w, 3)
    finite = torch.isfinite(depth) & (depth > 0)
    surface = origin[:, None] + torch.where(finite, depth, 0).reshape(b, -1, 1) * direction
    inside = ((surface >= bounds[0]) & (surface <= bounds[1])).all(-1)
    ok = finite.reshape(b, -1) & inside  # [B, H*W]
    weights = ok.to(torch.float32) + 1e-12  # a frame without valid pixels still samples
    pick = torch.multinomial(weights, num_rays, replacement=True, generator=generator)  # [B, R]
    gather = pick[..., None].expand(-1, -1, 3)
    direction = direction.gather(1, gather)
    ray_depth = torch.where(finite, depth, 0).reshape(b, -1).gather(1, pick)
    colour = rgb.reshape(b, 3, h * w).transpose(1, 2).gather(1, gather).to(torch.float32)
    if not rgb.dtype.is_floating_point:
        colour = colour / 255.0
    # slab test: depths where origin + z * direction crosses the box
    o = origin[:, None].expand_as(direction)
    safe = torch.where(direction.abs() < 1e-9, torch.full_like(direction, 1e-9), direction)
    t0, t1 = (bounds[0] - margin - o) / safe, (bounds[1] + margin - o) / safe
    near = torch.minimum(t0, t1).amax(-1).clamp(min=1e-3)
    far = torch.maximum(t0, t1).amin(-1)
    valid = ok.gather(1, pick) & (far > near)
    return RayBatch(
        origin=o, direction=direction, depth=ray_depth, rgb=colour, near=near, far=far, valid=valid
    )


def _positional_encoding(x: torch.Tensor, frequencies: int) -> torch.Tensor:
    scales = (2.0 ** torch.arange(frequencies, dtype=x.dtype, device=x.device)) * math.pi
    angles = x[..., None] * scales  # [..., 3, F]
    return torch.cat([x, angles.sin().flatten(-2), angles.cos().flatten(-2)], dim=-1)


class PonderV2Renderer(nn.Module):
    """Feature volume, SDF / colour field and NeuS rendering of PonderV2's pretraining.

    Args:
        in_channels: channels of the backbone's per-voxel features (SpUNet: 96; its CPU
            size: 32).
        bounds: ``[2, 3]`` world box (low, high) of the volume, metres.

    Keyword Args:
        volume_dim: channels of the dense volume (32).
        resolution: cells per axis of the volume (32).
        hidden_dim: width of the field's MLPs (64).
        frequencies: positional-encoding frequencies (4).
        truncation: near-surface band of the SDF losses, metres (0.03).
        uniform_samples, surface_samples: samples per ray (32 stratified, 16 near the depth).
        eikonal_points: samples per batch given the eikonal term (4,096).
        eikonal_step: central-difference step, metres (0.005, one voxel).
        weights: loss weights ``{"rgb", "depth", "sdf", "free_space", "eikonal"}``.

    Shapes:
        :meth:`volume`: features ``[V, in_channels]``, centres ``[V, 3]``, sample ``[V]``
        -> ``[B, volume_dim, R, R, R]``; :meth:`field`: ``[B, P, 3]`` -> sdf ``[B, P]``,
        geometry feature ``[B, P, 32]``; :meth:`render`: a :class:`RayBatch` of ``[B, R]``
        rays -> ``rgb [B, R, 3]``, ``depth [B, R]``, ``opacity [B, R]``.

    Examples:
        >>> import torch
        >>> bounds = torch.tensor([[-0.5, -0.5, 0.0], [0.5, 0.5, 0.5]])
        >>> r = PonderV2Renderer(8, bounds, resolution=8)
        >>> vol = r.volume(torch.randn(5, 8), torch.rand(5, 3) * 0.5, torch.tensor([0, 0, 1, 1, 1]), 2)
        >>> vol.shape
        torch.Size([2, 32, 8, 8, 8])
        >>> sdf, geo = r.field(vol, torch.rand(2, 10, 3) * 0.5)
        >>> sdf.shape, geo.shape
        (torch.Size([2, 10]), torch.Size([2, 10, 32]))
    """

    GEOMETRY_DIM = 32
    DEFAULT_WEIGHTS = {"rgb": 1.0, "depth": 1.0, "sdf": 10.0, "free_space": 10.0, "eikonal": 0.1}

    def __init__(
        self,
        in_channels: int,
        bounds: torch.Tensor,
        *,
        volume_dim: int = 32,
        resolution: int = 32,
        hidden_dim: int = 64,
        frequencies: int = 4,
        truncation: float = 0.03,
        uniform_samples: int = 32,
        surface_samples: int = 16,
        eikonal_points: int = 4096,
        eikonal_step: float = 0.005,
        weights: dict[str, float] | None = None,
    ) -> None:
        super().__init__()
        bounds = torch.as_tensor(bounds, dtype=torch.float32)
        if bounds.shape != (2, 3) or not bool((bounds[1] > bounds[0]).all()):
            raise ValueError(
                f"PonderV2Renderer: bounds must be [[low xyz], [high xyz]] with low < high, "
                f"got {bounds.tolist()}"
            )
        if resolution < 2 or uniform_samples < 2 or truncation <= 0:
            raise ValueError(
                "PonderV2Renderer: need resolution >= 2, uniform_samples >= 2, truncation > 0; "
                f"got {resolution}, {uniform_samples}, {truncation}"
            )
        unknown = set(weights or {}) - set(self.DEFAULT_WEIGHTS)
        if unknown:
            raise ValueError(
                f"PonderV2Renderer: unknown loss weights {sorted(unknown)}; "
                f"valid: {sorted(self.DEFAULT_WEIGHTS)}"
            )
        self.register_buffer("bounds", bounds)
        self.project = nn.Linear(in_channels, volume_dim)
        groups = max(1, volume_dim // 8)
        self.fill = nn.Sequential(
            nn.Conv3d(volume_dim, volume_dim, 3, padding=1),
            nn.GroupNorm(groups, volume_dim),
            nn.ReLU(),
            nn.Conv3d(volume_dim, volume_dim, 3, padding=1),
        )
        pe_dim = 3 * (1 + 2 * frequencies)
        self.sdf_net = nn.Sequential(
            nn.Linear(volume_dim + pe_dim, hidden_dim),
            nn.Softplus(beta=100),
            nn.Linear(hidden_dim, hidden_dim),
            nn.Softplus(beta=100),
            nn.Linear(hidden_dim, 1 + self.GEOMETRY_DIM),
        )
        self.colour_net = nn.Sequential(
            nn.Linear(self.GEOMETRY_DIM + 3, hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, 3),
        )
        self.variance = nn.Parameter(torch.tensor(0.3))  # NeuS: inv_s = exp(10 * variance)
        self.resolution = resolution
        self.volume_dim = volume_dim
        self.frequencies = frequencies
        self.truncation = float(truncation)
        self.uniform_samples = uniform_samples
        self.surface_samples = surface_samples
        self.eikonal_points = eikonal_points
        self.eikonal_step = float(eikonal_step)
        self.weights = {**self.DEFAULT_WEIGHTS, **(weights or {})}

    # ------------------------------------------------------------------ volume
    def volume(
        self, features: torch.Tensor, centres: torch.Tensor, sample: torch.Tensor, batch: int
    ) -> torch.Tensor:
        """Average-pools voxel features into the dense grid and fills it with the 3D CNN."""
        r, c = self.resolution, self.volume_dim
        low, high = self.bounds[0], self.bounds[1]
        cell = ((centres - low) / (high - low) * r).floor().long().clamp(0, r - 1)  # [V, 3]
        flat = ((sample * r + cell[:, 0]) * r + cell[:, 1]) * r + cell[:, 2]
        projected = self.project(features)
        sums = projected.new_zeros(batch * r**3, c).index_add(0, flat, projected)
        counts = torch.bincount(flat, minlength=batch * r**3).clamp(min=1).to(sums.dtype)
        grid = (sums / counts[:, None]).reshape(batch, r, r, r, c).permute(0, 4, 1, 2, 3)
        return self.fill(grid.contiguous())

    # ------------------------------------------------------------------ field
    def _normalized(self, points: torch.Tensor) -> torch.Tensor:
        low, high = self.bounds[0], self.bounds[1]
        return 2.0 * (points - low) / (high - low) - 1.0

    def field(
        self, volume: torch.Tensor, points: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """SDF (metres) and geometry feature at world ``points [B, P, 3]``."""
        g = self._normalized(points)
        # the volume is indexed [x, y, z]; grid_sample reads its grid as (W, H, D) = (z, y, x)
        feat = F.grid_sample(
            volume, g.flip(-1)[:, :, None, None], mode="bilinear", align_corners=False
        )  # [B, C, P, 1, 1]
        feat = feat[..., 0, 0].transpose(1, 2)  # [B, P, C]
        out = self.sdf_net(torch.cat([feat, _positional_encoding(g, self.frequencies)], -1))
        return out[..., 0], out[..., 1:]

    @property
    def inv_s(self) -> torch.Tensor:
        return torch.exp(10.0 * self.variance).clamp(1e-3, 1e6)

    # ------------------------------------------------------------------ rendering
    def sample_depths(self, rays: RayBatch, generator: torch.Generator | None = None):
        """Sorted sample depths ``[B, R, S]``: stratified in [near, far] plus around the depth."""
        near, far = rays.near[..., None], rays.far[..., None]
        n = self.uniform_samples
        steps = torch.arange(n, device=near.device, dtype=near.dtype)
        jitter = torch.rand(
            (*near.shape[:-1], n), device=near.device, dtype=near.dtype, generator=generator
        )
        z = near + (steps + jitter) / n * (far - near)
        if self.surface_samples:
            noise = torch.randn(
                (*near.shape[:-1], self.surface_samples),
                device=near.device,
                dtype=near.dtype,
                generator=generator,
            )
            around = rays.depth[..., None] + self.truncation * noise
            z = torch.cat([z, torch.minimum(torch.maximum(around, near), far)], -1)
        return z.sort(-1).values

    def render(
        self, volume: torch.Tensor, rays: RayBatch, z: torch.Tensor, sdf_fn=None
    ) -> dict[str, torch.Tensor]:
        """NeuS rendering of the rays at sample depths ``z [B, R, S]``.

        ``sdf_fn`` replaces the learned field's SDF (points ``[B, P, 3]`` -> ``[B, P]``), e.g.
        an analytic surface in a test; colour then stays the learned one.
        """
        b, r, s = z.shape
        points = rays.origin[..., None, :] + z[..., None] * rays.direction[..., None, :]
        sdf, geo = self.field(volume, points.reshape(b, r * s, 3))
        if sdf_fn is not None:
            sdf = sdf_fn(points.reshape(b, r * s, 3))
        sdf, geo = sdf.reshape(b, r, s), geo.reshape(b, r, s, -1)
        view = F.normalize(rays.direction, dim=-1)[..., None, :].expand(b, r, s, 3)
        colour = torch.sigmoid(self.colour_net(torch.cat([geo, view], -1)))
        phi = torch.sigmoid(sdf * self.inv_s)
        alpha = ((phi[..., :-1] - phi[..., 1:]) / (phi[..., :-1] + _ALPHA_EPS)).clamp(0.0, 1.0)
        transmittance = torch.cumprod(
            torch.cat([torch.ones_like(alpha[..., :1]), 1.0 - alpha + 1e-7], -1), -1
        )[..., :-1]
        w = alpha * transmittance  # [B, R, S-1]
        mid = 0.5 * (z[..., :-1] + z[..., 1:])
        return {
            "rgb": (w[..., None] * colour[..., :-1, :]).sum(-2),
            "depth": (w * mid).sum(-1),
            "opacity": w.sum(-1),
            "sdf": sdf,
            "z": z,
            "points": points,
        }

    # ------------------------------------------------------------------ losses
    def losses(
        self, volume: torch.Tensor, rays: RayBatch, generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """Every term and their weighted sum ``"loss"`` (scalars), on the valid rays."""
        z = self.sample_depths(rays, generator)
        out = self.render(volume, rays, z)
        valid = rays.valid
        n_rays = valid.sum().clamp(min=1)
        loss_rgb = ((out["rgb"] - rays.rgb).abs().mean(-1) * valid).sum() / n_rays
        loss_depth = ((out["depth"] - rays.depth).abs() * valid).sum() / n_rays
        gap = rays.depth[..., None] - z  # > 0 in front of the observed surface
        near_surface = (gap.abs() <= self.truncation) & valid[..., None]
        free = (gap > self.truncation) & valid[..., None]
        sdf = out["sdf"]
        loss_sdf = ((sdf - gap).abs() * near_surface).sum() / near_surface.sum().clamp(min=1)
        loss_free = (F.relu(self.truncation - sdf) * free).sum() / free.sum().clamp(min=1)
        loss_eik = self._eikonal(volume, out["points"], valid, generator)
        terms = {
            "loss_rgb": loss_rgb,
            "loss_depth": loss_depth,
            "loss_sdf": loss_sdf,
            "loss_free_space": loss_free,
            "loss_eikonal": loss_eik,
        }
        w = self.weights
        total = (
            w["rgb"] * loss_rgb
            + w["depth"] * loss_depth
            + w["sdf"] * loss_sdf
            + w["free_space"] * loss_free
            + w["eikonal"] * loss_eik
        )
        return {"loss": total, **terms, "inv_s": self.inv_s.detach()}

    def _eikonal(self, volume, points, valid, generator) -> torch.Tensor:
        b = points.shape[0]
        candidates = points[valid].reshape(-1, 3)  # [M, 3] samples of valid rays, all frames
        sample_of = (
            torch.arange(b, device=points.device)[:, None, None]
            .expand(valid.shape[0], valid.shape[1], points.shape[2])[valid]
            .reshape(-1)
        )
        if candidates.shape[0] == 0:
            return points.new_zeros(())
        k = min(self.eikonal_points, candidates.shape[0])
        idx = torch.randperm(candidates.shape[0], device=points.device, generator=generator)[:k]
        p, which = candidates[idx], sample_of[idx]
        eye = torch.eye(3, device=p.device, dtype=p.dtype) * self.eikonal_step
        probes = torch.cat([p[:, None] + eye, p[:, None] - eye], 1)  # [k, 6, 3]
        # evaluate each probe against its own frame's volume
        grads = []
        for i in range(b):
            mine = which == i
            if mine.any():
                sdf, _ = self.field(volume[i : i + 1], probes[mine].reshape(1, -1, 3))
                sdf = sdf.reshape(-1, 6)
                grads.append((sdf[:, :3] - sdf[:, 3:]) / (2 * self.eikonal_step))
        grad = torch.cat(grads)
        return ((grad.norm(dim=-1) - 1.0) ** 2).mean()
