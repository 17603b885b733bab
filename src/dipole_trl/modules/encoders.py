"""Per-modality observation encoders of DIPOLE: RGB, point cloud, proprioception.

Plain ``nn.Module``s, tensors in and tensors out; the policy binds them to tensordict
keys. Each encoder maps any leading batch dimensions ``*B`` through unchanged.

Reference: Tang et al., "DIPOLE: Fusing Vision and Geometry for Robust Visuomotor
Generalization", Sec. 3.1 and Appendix A (ResNet-18 512-d, DP3 PointNet 128-d,
MLP 64-d).
"""

from __future__ import annotations

import torch
from torch import nn
from torchvision.models import resnet18

__all__ = ["ResNet18Encoder", "SpatialSoftmax", "PointNetEncoder", "ProprioEncoder"]


def _group_norm(num_channels: int) -> nn.GroupNorm:
    # The paper trains ResNet-18 from scratch with BatchNorm replaced by GroupNorm;
    # Diffusion Policy uses num_groups = channels // 16 for this swap.
    return nn.GroupNorm(num_channels // 16, num_channels)


class SpatialSoftmax(nn.Module):
    """Keypoints of a feature map: a 1x1 convolution to ``K`` maps, a softmax over each
    map's pixels, and the expected ``(x, y)`` of each in ``[-1, 1]`` (Levine et al. 2016).

    Diffusion Policy pools its ResNet this way (through robomimic, which this project does
    not depend on: its pins are older than ours); the op is a softmax and two weighted sums.

    Args:
        in_channels: channels ``C`` of the feature map.
        num_keypoints: ``K``.

    Shapes:
        features: ``[N, C, h, w]``; returns ``[N, 2 K]`` (``x`` then ``y`` per keypoint).

    Examples:
        >>> import torch
        >>> SpatialSoftmax(512, 32)(torch.randn(2, 512, 3, 3)).shape
        torch.Size([2, 64])
    """

    def __init__(self, in_channels: int, num_keypoints: int = 32) -> None:
        super().__init__()
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, kernel_size=1)
        self.num_keypoints = num_keypoints

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        maps = self.keypoints(features).float()
        n, k, h, w = maps.shape
        attention = maps.reshape(n, k, h * w).softmax(dim=-1)
        ys, xs = torch.meshgrid(
            torch.linspace(-1.0, 1.0, h, device=maps.device),
            torch.linspace(-1.0, 1.0, w, device=maps.device),
            indexing="ij",
        )
        x = attention @ xs.reshape(-1)
        y = attention @ ys.reshape(-1)
        return torch.stack([x, y], dim=-1).reshape(n, 2 * k).to(features.dtype)


class ResNet18Encoder(nn.Module):
    """ResNet-18 trained from scratch, every BatchNorm replaced by GroupNorm(C/16, C).

    The classification head is dropped; global average pooling gives a 512-d feature (the
    paper's). ``pool="spatial_softmax"`` pools as Diffusion Policy does instead: 32
    keypoints of the last feature map (:class:`SpatialSoftmax`), projected to 512-d. With
    ``in_channels=3`` and average pooling the network has exactly 11,176,512 parameters.

    Args:
        in_channels: input channels; 3 for RGB, 4 for the RGB-D baseline.
        pool: ``"avg"`` (the paper) or ``"spatial_softmax"`` (Diffusion Policy).

    Shapes:
        image: float ``[*B, in_channels, H, W]`` (already normalized), H, W >= 32.
        returns: ``[*B, 512]``.

    Examples:
        >>> import torch
        >>> enc = ResNet18Encoder()
        >>> enc(torch.randn(2, 3, 3, 64, 64)).shape
        torch.Size([2, 3, 512])
    """

    out_dim = 512

    def __init__(self, in_channels: int = 3, pool: str = "avg") -> None:
        super().__init__()
        if pool not in ("avg", "spatial_softmax"):
            raise ValueError(f"pool: got {pool!r}, expected 'avg' or 'spatial_softmax'")
        net = resnet18(weights=None, norm_layer=_group_norm)
        if in_channels != 3:
            net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        net.fc = nn.Identity()
        if pool == "spatial_softmax":  # torchvision's forward: avgpool, flatten, fc
            net.avgpool = SpatialSoftmax(512, 32)
            net.fc = nn.Linear(64, self.out_dim)
        self.net = net
        self.in_channels = in_channels
        self.pool = pool
        # channels-last (NHWC) is the layout oneDNN's and cuDNN's bf16 convolutions run
        # natively; in NCHW every convolution reorders its input (docs/performance.md)
        self.set_memory_format(torch.channels_last)

    def set_memory_format(self, memory_format: torch.memory_format) -> ResNet18Encoder:
        """Lays out the weights and the inputs as ``torch.channels_last`` (the default) or
        ``torch.contiguous_format`` (NCHW); the values, and so the outputs, are the same."""
        self.memory_format = memory_format
        self.net.to(memory_format=memory_format)
        return self

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if image.ndim < 3 or image.shape[-3] != self.in_channels or min(image.shape[-2:]) < 32:
            raise ValueError(
                f"ResNet18Encoder: got image shape {list(image.shape)}, expected "
                f"[*B, {self.in_channels}, H, W] with H, W >= 32"
            )
        batch = image.shape[:-3]
        image = image.reshape(-1, *image.shape[-3:]).contiguous(memory_format=self.memory_format)
        feature = self.net(image)
        return feature.reshape(*batch, self.out_dim)


class PointNetEncoder(nn.Module):
    """DP3-style PointNet: per-point MLP with LayerNorm + ReLU, max-pool, projection.

    Per point ``in_channels -> 64 -> 128 -> 256`` (Linear, LayerNorm, ReLU each), a max
    over the points, then ``Linear(256, out_dim) + LayerNorm``. Works for any number of
    points. ``in_channels=6`` takes ``[xyz, rgb]`` per point (the early-fusion ablation).

    Args:
        in_channels: per-point input features (3 for xyz).
        out_dim: feature size (DIPOLE: 128; DP3 itself uses 64).

    Shapes:
        points: float ``[*B, N, in_channels]``.
        returns: ``[*B, out_dim]``.

    Examples:
        >>> import torch
        >>> enc = PointNetEncoder()
        >>> enc(torch.randn(4, 1024, 3)).shape
        torch.Size([4, 128])
    """

    def __init__(self, in_channels: int = 3, out_dim: int = 128) -> None:
        super().__init__()
        dims = (in_channels, 64, 128, 256)
        layers: list[nn.Module] = []
        for d_in, d_out in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(d_in, d_out), nn.LayerNorm(d_out), nn.ReLU()]
        self.point_mlp = nn.Sequential(*layers)
        self.projection = nn.Sequential(nn.Linear(dims[-1], out_dim), nn.LayerNorm(out_dim))
        self.in_channels = in_channels
        self.out_dim = out_dim

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.ndim < 2 or points.shape[-1] != self.in_channels or points.shape[-2] == 0:
            raise ValueError(
                f"PointNetEncoder: got points shape {list(points.shape)}, expected "
                f"[*B, N, {self.in_channels}] with N >= 1"
            )
        per_point = self.point_mlp(points)
        return self.projection(per_point.amax(dim=-2))


class ProprioEncoder(nn.Module):
    """Small MLP for proprioception: ``Linear(Dp, hidden), ReLU, Linear(hidden, out_dim)``.

    Args:
        in_dim: proprioception size ``Dp``.
        out_dim: feature size (paper: 64).
        hidden_dim: hidden width.

    Shapes:
        proprio: float ``[*B, Dp]``; returns ``[*B, out_dim]``.

    Examples:
        >>> import torch
        >>> ProprioEncoder(9)(torch.randn(5, 9)).shape
        torch.Size([5, 64])
    """

    def __init__(self, in_dim: int, out_dim: int = 64, hidden_dim: int = 64) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, out_dim)
        )
        self.in_dim = in_dim
        self.out_dim = out_dim

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        if proprio.shape[-1] != self.in_dim:
            raise ValueError(
                f"ProprioEncoder: got proprio shape {list(proprio.shape)}, expected [*B, {self.in_dim}]"
            )
        return self.net(proprio)
