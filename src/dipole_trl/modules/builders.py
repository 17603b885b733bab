"""The observation encoder of each model, built by the builder registered for its class.

A model is one :class:`~dipole_trl.configs.encoders.EncoderConfig` class (its options,
torch-free) and one builder here, ``PolicyConfig -> ObservationEncoder``; the U-Net and
the noise schedule around the encoder are every model's (``policy.py``). A builder is
found through the class's bases, so a model class derived from another builds like it
unless it registers its own. Builders read the parts a class declares (``rgb``,
``points``, ``fusion``, ...), never a model's name.

* :func:`build_dipole_family` -- ResNet-18 and / or PointNet, modality dropout and a
  fusion: DIPOLE, its ablations, ``rgb_resnet18`` and ``pc_dp3``.
* the baselines with encoders of their own register theirs in ``baselines.py``.

Examples:
    >>> from dipole_trl.configs.policy import PolicyConfig
    >>> enc = build_encoder(PolicyConfig.for_model("pc_dp3", proprio_dim=9))
    >>> type(enc.point_encoder).__name__, enc.rgb_encoder is None
    ('PointNetEncoder', True)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

from dipole_trl.configs.encoders import (
    DipoleConcatConfig,
    DipoleConfig,
    DipoleEarlyFusionConfig,
    DipoleNoDropoutConfig,
    EncoderConfig,
    PcDp3Config,
    RgbResNet18Config,
)
from dipole_trl.modules.condition import ObservationEncoder
from dipole_trl.modules.encoders import PointNetEncoder, ProprioEncoder, ResNet18Encoder
from dipole_trl.modules.fusion import ConcatFusion, ModalityDropout, SharedLatentCrossAttention

if TYPE_CHECKING:
    from dipole_trl.configs.policy import PolicyConfig

__all__ = ["Builder", "build_dipole_family", "build_encoder", "encoder_builder"]

Builder = Callable[["PolicyConfig"], ObservationEncoder]
B = TypeVar("B", bound=Callable)
_BUILDERS: dict[type[EncoderConfig], Builder] = {}


def encoder_builder(*classes: type[EncoderConfig]) -> Callable[[B], B]:
    """Registers the decorated ``PolicyConfig -> ObservationEncoder`` for the model ``classes``.

    Raises:
        TypeError: a class that is no EncoderConfig.
        ValueError: a class with a builder already.
    """

    def register(builder: B) -> B:
        for cls in classes:
            if not (isinstance(cls, type) and issubclass(cls, EncoderConfig)):
                raise TypeError(f"encoder_builder: got {cls!r}, expected an EncoderConfig class")
            if cls in _BUILDERS:
                raise ValueError(f"encoder_builder: {cls.__name__} has a builder already")
            _BUILDERS[cls] = builder
        return builder

    return register


def build_encoder(cfg: PolicyConfig) -> ObservationEncoder:
    """The observation encoder of ``cfg``'s model, from the builder of its class (or a base's).

    Raises:
        LookupError: no builder is registered for the class or any of its bases.
    """
    for cls in type(cfg.encoder).__mro__:
        if cls in _BUILDERS:
            return _BUILDERS[cls](cfg)
    raise LookupError(
        f"model {cfg.model!r}: no encoder builder for {type(cfg.encoder).__name__}; register one "
        "with @dipole_trl.modules.builders.encoder_builder(...) in the module that defines it"
    )


@encoder_builder(
    DipoleConfig, DipoleNoDropoutConfig, DipoleConcatConfig, DipoleEarlyFusionConfig,
    RgbResNet18Config, PcDp3Config,
)  # fmt: skip
def build_dipole_family(cfg: PolicyConfig) -> ObservationEncoder:
    """ResNet-18 and / or PointNet, modality dropout and a fusion, as the model's parts say."""
    enc = cfg.encoder
    rgb_encoder = point_encoder = dropout = fusion = None
    if enc.rgb:
        rgb_encoder = ResNet18Encoder(in_channels=enc.rgb_in_channels, pool=enc.rgb_pool)
    if enc.points:
        in_channels = 6 if enc.point_color else 3
        point_encoder = PointNetEncoder(in_channels=in_channels, out_dim=enc.point_feature_dim)
    if enc.fusion is not None:
        # dipole_no_dropout keeps the (inert, p = 0) module so that its weights line up
        dropout = ModalityDropout(
            enc.dropout_p,
            granularity=getattr(enc, "dropout_granularity", "step"),
            keep_one=getattr(enc, "dropout_keep_one", False),
        )
        if enc.fusion == "concat":
            fusion = ConcatFusion(rgb_encoder.out_dim, enc.point_feature_dim)
        else:
            fusion = SharedLatentCrossAttention(
                rgb_encoder.out_dim,
                enc.point_feature_dim,
                enc.fusion_dim,
                enc.num_heads,
                residual=enc.residual,
            )
    return ObservationEncoder(
        ProprioEncoder(cfg.proprio_dim, cfg.proprio_feature_dim),
        rgb_encoder=rgb_encoder,
        point_encoder=point_encoder,
        dropout=dropout,
        fusion=fusion,
    )
