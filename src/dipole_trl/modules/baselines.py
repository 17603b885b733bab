"""The paper's single-modality baselines that need an encoder DIPOLE lacks: one place.

Appendix "Baseline Encoders": every baseline shares DIPOLE's proprio MLP and diffusion
head and differs only in the observation encoder. :func:`build_observation_encoder`
builds that encoder for the names below; ``make_policy`` calls it for these names and
builds the U-Net and the noise schedule around it as for DIPOLE.

=================  =========================================  ==================  ==========
name               observation encoder                        input               feature
=================  =========================================  ==================  ==========
``rgbd_resnet18``  GroupNorm ResNet-18 on 4 channels          RGB-D image         512
``rgbd_vit``       timm ViT from scratch, CLS token           RGB-D image         768 / 192
``rgbd_multimae``  MultiMAE (rgb + depth adapters, one ViT)   RGB-D image         768 / 192
``pc_ponderv2``    PonderV2's SpUNet, 5 mm voxels, max-pool   point cloud (xyz)   128
=================  =========================================  ==================  ==========

(``rgb_resnet18`` and ``pc_dp3`` are built in ``policy.py`` with DIPOLE's own encoders.)
The RGB-D encoders read ``[*B, 4, H, W]``: the RGB channels in ``[-1, 1]`` and the
depth channel of :func:`~dipole_trl.modules.depth.normalize_depth`; they sit in the
``rgb_encoder`` slot of the :class:`~dipole_trl.modules.condition.ObservationEncoder`
(so ``encoder_grad_norms`` reports them as ``rgb_encoder``). ``pc_ponderv2`` reads the
point cloud in metres (its voxel size is metric) and needs the ``ponderv2`` extra.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from torch import nn

from dipole_trl.modules.condition import ObservationEncoder
from dipole_trl.modules.depth import DEFAULT_MAX_DEPTH, DepthNormalizer
from dipole_trl.modules.encoders import ProprioEncoder, ResNet18Encoder

if TYPE_CHECKING:
    from dipole_trl.modules.vit import ViTConfigName

__all__ = ["BASELINE_NAMES", "BaselineName", "build_observation_encoder", "pretrained_from"]

BaselineName = Literal["rgbd_resnet18", "rgbd_vit", "rgbd_multimae", "pc_ponderv2"]
BASELINE_NAMES: tuple[str, ...] = BaselineName.__args__


def build_observation_encoder(
    name: BaselineName,
    *,
    proprio_dim: int,
    image_size: int,
    proprio_feature_dim: int = 64,
    max_depth: float = DEFAULT_MAX_DEPTH,
    vit_config: ViTConfigName = "base",
    spunet_config: Literal["ponderv2", "cpu"] = "ponderv2",
    voxel_size: float = 0.005,
    point_feature_dim: int = 128,
    rgb_pool: Literal["avg", "spatial_softmax"] = "avg",
) -> ObservationEncoder:
    """The observation encoder of one baseline (table in the module docstring).

    Args:
        name: ``"rgbd_resnet18"``, ``"rgbd_vit"``, ``"rgbd_multimae"`` or ``"pc_ponderv2"``.

    Keyword Args:
        proprio_dim: ``Dp``; the proprio MLP is DIPOLE's (``proprio_feature_dim`` out).
        image_size: ``H = W`` of the RGB-D input (the ViTs' patch grid depends on it).
        max_depth: metres mapped to ``+1`` by the depth normalization.
        vit_config: ``"base"`` (ViT-B/16, paper scale) or ``"cpu"`` for the two ViTs.
        spunet_config: ``"ponderv2"`` (paper scale) or ``"cpu"`` for ``pc_ponderv2``.
        voxel_size: ``pc_ponderv2``'s voxel edge in metres.
        point_feature_dim: ``pc_ponderv2``'s pooled feature (128).
        rgb_pool: ``rgbd_resnet18``'s pooling (``"avg"``, or ``"spatial_softmax"``).

    Returns:
        An :class:`ObservationEncoder`: ``(proprio [*B, To, Dp], rgb=[*B, To, 3, H, W],
        depth=[*B, To, H, W])`` or ``(proprio, points=[*B, To, N, 3])`` -> ``[*B, To * step_dim]``.

    Examples:
        >>> import torch
        >>> enc = build_observation_encoder("rgbd_vit", proprio_dim=9, image_size=32, vit_config="cpu")
        >>> enc(torch.randn(2, 1, 9), rgb=torch.rand(2, 1, 3, 32, 32) * 2 - 1,
        ...     depth=torch.rand(2, 1, 32, 32)).shape
        torch.Size([2, 256])
    """
    if name not in BASELINE_NAMES:
        raise ValueError(f"unknown baseline {name!r}; valid names: {', '.join(BASELINE_NAMES)}")
    proprio = ProprioEncoder(proprio_dim, proprio_feature_dim)
    if name == "pc_ponderv2":
        from dipole_trl.modules.spunet import SPUNET_CONFIGS, SpUNetEncoder  # the extra

        if spunet_config not in SPUNET_CONFIGS:
            raise ValueError(
                f"spunet_config: got {spunet_config!r}, expected one of {sorted(SPUNET_CONFIGS)}"
            )
        point = SpUNetEncoder(
            voxel_size=voxel_size, out_dim=point_feature_dim, **SPUNET_CONFIGS[spunet_config]
        )
        return ObservationEncoder(proprio, point_encoder=point)
    if name == "rgbd_resnet18":
        image = ResNet18Encoder(in_channels=4, pool=rgb_pool)
    elif name == "rgbd_vit":  # timm, imported where used: the DIPOLE path runs on torch alone
        from dipole_trl.modules.vit import RGBDViTEncoder

        image = RGBDViTEncoder(image_size, config=vit_config)
    else:
        from dipole_trl.modules.multimae import MultiMAEEncoder

        image = MultiMAEEncoder(image_size, config=vit_config)
    return ObservationEncoder(
        proprio, rgb_encoder=image, depth_normalizer=DepthNormalizer(max_depth=max_depth)
    )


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
