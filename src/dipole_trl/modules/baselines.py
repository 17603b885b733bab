"""The paper's single-modality baselines that need an encoder DIPOLE lacks: their builders.

Appendix "Baseline Encoders": every baseline shares DIPOLE's proprio MLP and diffusion
head and differs only in the observation encoder. Each builder below is registered for
its model's class (:mod:`dipole_trl.configs.encoders`); ``make_policy`` builds the U-Net
and the noise schedule around it as for DIPOLE.

=================  =========================================  ==================  ==========
model              observation encoder                        input               feature
=================  =========================================  ==================  ==========
``rgbd_resnet18``  GroupNorm ResNet-18 on 4 channels          RGB-D image         512
``rgbd_vit``       timm ViT from scratch, CLS token           RGB-D image         768 / 192
``rgbd_multimae``  MultiMAE (rgb + depth adapters, one ViT)   RGB-D image         768 / 192
``pc_ponderv2``    PonderV2's SpUNet, 5 mm voxels, max-pool   point cloud (xyz)   128
=================  =========================================  ==================  ==========

(``rgb_resnet18`` and ``pc_dp3`` are built with DIPOLE's own encoders, ``builders.py``.)
The RGB-D encoders read ``[*B, 4, H, W]``: the RGB channels in ``[-1, 1]`` and the
depth channel of :func:`~dipole_trl.modules.depth.normalize_depth`; they sit in the
``rgb_encoder`` slot of the :class:`~dipole_trl.modules.condition.ObservationEncoder`
(so ``encoder_grad_norms`` reports them as ``rgb_encoder``). ``pc_ponderv2`` reads the
point cloud in metres (its voxel size is metric) and needs the ``ponderv2`` extra.

Examples:
    >>> import torch
    >>> from dipole_trl.configs.policy import PolicyConfig
    >>> cfg = PolicyConfig.for_model("rgbd_vit", proprio_dim=9, image_size=32, vit_config="cpu")
    >>> enc = build_rgbd_vit(cfg)
    >>> enc(torch.randn(2, 1, 9), rgb=torch.rand(2, 1, 3, 32, 32) * 2 - 1,
    ...     depth=torch.rand(2, 1, 32, 32)).shape
    torch.Size([2, 256])
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from torch import nn

from dipole_trl.configs.encoders import (
    PcPonderV2Config,
    RgbdMultiMAEConfig,
    RgbdResNet18Config,
    RgbdViTConfig,
)
from dipole_trl.modules.builders import encoder_builder
from dipole_trl.modules.condition import ObservationEncoder
from dipole_trl.modules.depth import DepthNormalizer
from dipole_trl.modules.encoders import ProprioEncoder, ResNet18Encoder

if TYPE_CHECKING:
    from dipole_trl.configs.policy import PolicyConfig

__all__ = [
    "build_pc_ponderv2",
    "build_rgbd_multimae",
    "build_rgbd_resnet18",
    "build_rgbd_vit",
    "pretrained_from",
]


def _proprio(cfg: PolicyConfig) -> ProprioEncoder:
    return ProprioEncoder(cfg.proprio_dim, cfg.proprio_feature_dim)


def _rgbd(cfg: PolicyConfig, image: nn.Module) -> ObservationEncoder:
    """An RGB-D image encoder in the ``rgb_encoder`` slot, with the depth normalization."""
    normalizer = DepthNormalizer(max_depth=cfg.encoder.max_depth)
    return ObservationEncoder(_proprio(cfg), rgb_encoder=image, depth_normalizer=normalizer)


def _seen_size(cfg: PolicyConfig) -> int:
    """The side of the image the encoder sees (the ViTs' patch grid depends on it)."""
    return cfg.encoder.crop_size or cfg.image_size


@encoder_builder(RgbdResNet18Config)
def build_rgbd_resnet18(cfg: PolicyConfig) -> ObservationEncoder:
    """The GroupNorm ResNet-18 on RGB + normalized depth, 4 channels."""
    return _rgbd(cfg, ResNet18Encoder(in_channels=4, pool=cfg.encoder.rgb_pool))


@encoder_builder(RgbdViTConfig)
def build_rgbd_vit(cfg: PolicyConfig) -> ObservationEncoder:
    """A timm ViT from scratch on RGB-D (timm is imported here: DIPOLE runs on torch alone)."""
    from dipole_trl.modules.vit import RGBDViTEncoder

    return _rgbd(cfg, RGBDViTEncoder(_seen_size(cfg), config=cfg.encoder.vit_config))


@encoder_builder(RgbdMultiMAEConfig)
def build_rgbd_multimae(cfg: PolicyConfig) -> ObservationEncoder:
    """MultiMAE: RGB and depth patch adapters, one shared ViT."""
    from dipole_trl.modules.multimae import MultiMAEEncoder

    return _rgbd(cfg, MultiMAEEncoder(_seen_size(cfg), config=cfg.encoder.vit_config))


@encoder_builder(PcPonderV2Config)
def build_pc_ponderv2(cfg: PolicyConfig) -> ObservationEncoder:
    """PonderV2's SpUNet over ``voxel_size`` voxels, max-pooled (the ``ponderv2`` extra)."""
    from dipole_trl.modules.spunet import SPUNET_CONFIGS, SpUNetEncoder  # the extra

    enc = cfg.encoder
    point = SpUNetEncoder(
        voxel_size=enc.voxel_size,
        out_dim=enc.point_feature_dim,
        **SPUNET_CONFIGS[enc.spunet_config],
    )
    return ObservationEncoder(_proprio(cfg), point_encoder=point)


def pretrained_from(policy: nn.Module) -> str | None:
    """What a result's ``"pretrained"`` field should say: the checkpoint an encoder of
    ``policy`` was loaded from (its ``pretrained_from``), or ``None`` (from scratch).

    Examples:
        >>> from dipole_trl import make_policy
        >>> print(pretrained_from(make_policy("rgbd_multimae", action_dim=9, proprio_dim=9,
        ...                                   image_size=32, vit_config="cpu")))
        None
    """
    labels = {m.pretrained_from for m in policy.modules() if getattr(m, "pretrained_from", None)}
    if len(labels) > 1:
        raise ValueError(
            f"pretrained_from: the policy's encoders come from several checkpoints {sorted(labels)}"
        )
    return labels.pop() if labels else None
