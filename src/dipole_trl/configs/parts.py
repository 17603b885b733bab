"""The parts a model is made of, each with its options and Table S1's defaults, written once.

A model's class (:mod:`dipole_trl.configs.encoders`) inherits the parts it has; what each
option accepts is one table (:data:`CHECKS`), read by every model. Torch-free.

Examples:
    >>> ResNetImage(), Dropout().dropout_p
    (ResNetImage(crop_size=0, rgb_in_channels=3, rgb_pool='avg'), 0.2)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, Literal

try:  # on the command line a model's boolean option takes a value (--dropout-keep-one True)
    from tyro.conf import FlagConversionOff as _TakesValue
except ImportError:  # no command line here (the bench machine has torch alone)
    _TakesValue = None

__all__ = [
    "CHECKS",
    "Attention",
    "Crop",
    "DepthImage",
    "Dropout",
    "Granularity",
    "PointNet",
    "ResNetImage",
    "ResNetPool",
    "SpUNetConfig",
    "ViTConfig",
]

Granularity = Literal["step", "sample"]
ViTConfig = Literal["base", "cpu"]
SpUNetConfig = Literal["ponderv2", "cpu"]

def _positive_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 1


def _length(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0


#: What each option accepts: ``field -> (test, what is expected)``; one table for all models.
CHECKS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "rgb_in_channels": (_positive_int, "an integer >= 1"),
    "crop_size": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
                  "0 (no crop) or an integer >= 1"),
    "rgb_pool": (lambda v: v in ("avg", "spatial_softmax"),
                 "'avg' (the paper) or 'spatial_softmax'"),
    "point_feature_dim": (_positive_int, "an integer >= 1"),
    "max_depth": (_length, "a length > 0 (metres)"),
    "vit_config": (lambda v: v in ViTConfig.__args__, f"one of {ViTConfig.__args__}"),
    "spunet_config": (lambda v: v in SpUNetConfig.__args__, f"one of {SpUNetConfig.__args__}"),
    "voxel_size": (_length, "a length > 0 (metres)"),
    "dropout_p": (lambda v: isinstance(v, (int, float)) and 0.0 <= float(v) < 1.0,
                  "a probability in [0, 1)"),
    "dropout_granularity": (lambda v: v in Granularity.__args__, f"one of {Granularity.__args__}"),
    "dropout_keep_one": (lambda v: v in (True, False), "a bool"),
    "fusion_dim": (_positive_int, "an integer >= 1"),
    "num_heads": (_positive_int, "an integer >= 1"),
}  # fmt: skip


# Table S1's values, each written once, on the part that has it
@dataclass(frozen=True)
class Crop:
    crop_size: int = 0
    """Diffusion Policy's augmentation, a random ``crop_size`` square of each frame in
    training and the centred one at inference (``modules/crop.py``); 0: no crop (the
    paper is silent on augmentation)."""


@dataclass(frozen=True)
class ResNetPool:
    rgb_pool: Literal["avg", "spatial_softmax"] = "avg"
    """``"avg"``, the paper's global average pooling, or ``"spatial_softmax"``, Diffusion
    Policy's 32 keypoints (every model with a ResNet-18)."""


@dataclass(frozen=True)
class ResNetImage(ResNetPool, Crop):
    rgb_in_channels: int = 3
    """Input channels of the GroupNorm ResNet-18."""


@dataclass(frozen=True)
class DepthImage(Crop):
    max_depth: float = 3.0
    """Metres mapped to +1 by the depth normalization."""


@dataclass(frozen=True)
class PointNet:
    point_feature_dim: int = 128
    """The point encoder's output (DIPOLE's PointNet; DP3's is 64)."""


@dataclass(frozen=True)
class Dropout:
    dropout_p: float = 0.2
    """Probability of masking each of RGB / point cloud (Algorithm 1)."""
    dropout_granularity: Granularity = "step"
    """``"step"``, one draw per batch (Algorithm 1), or ``"sample"``, one per element."""
    dropout_keep_one: Annotated[bool, _TakesValue] = False
    """Never mask both modalities in one draw (False: Eq. 2 allows it)."""


@dataclass(frozen=True)
class Attention:
    fusion_dim: int = 256
    """Shared latent width of the cross-attention."""
    num_heads: int = 8
    """Attention heads; divides ``fusion_dim``."""
