"""The model registry: each ``make_policy`` name is one small :class:`EncoderConfig` class.

Every model shares the proprioception MLP and the diffusion head (their options are
:class:`~dipole_trl.configs.policy.PolicyConfig`'s); what tells models apart is the
observation encoder. A model's class holds only that encoder's own options, with the
paper's Table S1 values as its defaults, and says in class attributes what the model is
made of (its parts), its display name (the paper's column) and its place in the result
tables. A model is the parts it inherits (:mod:`dipole_trl.configs.parts`). Its network
is built by the builder registered for its class beside the networks
(:func:`dipole_trl.modules.builders.encoder_builder`). This module imports no torch.

A new model is one class and one builder::

    @register_model
    @dataclass(frozen=True)
    class MeanPointsConfig(EncoderConfig):
        name, display_name, points = "mean_points", "Mean-pooled points", True
        point_feature_dim: int = 32

    @encoder_builder(MeanPointsConfig)          # dipole_trl.modules.builders
    def build_mean_points(cfg: PolicyConfig) -> ObservationEncoder: ...

    make_policy("mean_points", action_dim=9, proprio_dim=9)

A model that must reach other processes (the grid's cells, ``torchrun`` ranks, an
evaluation of its checkpoint) is published as an entry point of the group
:data:`ENTRY_POINT_GROUP`, naming its class (whose module registers its builder)::

    [project.entry-points."dipole_trl.models"]
    mean_points = "my_package.models:MeanPointsConfig"

The registry loads that group the first time a name is looked up or listed, in every
process, so ``python -m dipole_trl.train --model mean_points`` and the grid accept it.

Examples:
    >>> model_class("pc_dp3")()
    PcDp3Config(point_feature_dim=64)
    >>> model_class("dipole_no_dropout").fixed
    {'dropout_p': 0.0}
    >>> model_names()[:3]
    ('dipole', 'rgb_resnet18', 'rgbd_resnet18')
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, fields
from importlib.metadata import entry_points
from typing import Any, ClassVar, Literal

from dipole_trl.configs.errors import ConfigError
from dipole_trl.configs.parts import (
    CHECKS,
    Attention,
    DepthImage,
    Dropout,
    PointNet,
    ResNetImage,
    ResNetPool,
    SpUNetConfig,
    ViTConfig,
)

__all__ = [
    "ENTRY_POINT_GROUP",
    "MODEL_NAMES",
    "EncoderConfig",
    "ModelName",
    "model_class",
    "model_names",
    "process_wide_model_names",
    "register_model",
    "registered",
    "unregister_model",
]

#: A ``make_policy`` name: one of :func:`model_names`.
ModelName = str


@dataclass(frozen=True)
class EncoderConfig:
    """A model: its observation encoder's options (fields) and what it is made of (class
    attributes). Subclasses are registered with :func:`register_model`."""

    name: ClassVar[str]
    """The ``make_policy`` name."""
    display_name: ClassVar[str]
    """The paper's column name (the tables' header)."""
    table_order: ClassVar[int] = 1000
    """Column order in the result tables (lower first; ties by name)."""
    rgb: ClassVar[bool] = False
    """Has an image encoder (``image_encoder``)."""
    points: ClassVar[bool] = False
    """Has a point-cloud encoder (``point_encoder``)."""
    depth: ClassVar[bool] = False
    """The image is RGB-D: metric depth joins it as a 4th channel."""
    point_color: ClassVar[bool] = False
    """The point encoder reads ``[x, y, z, r, g, b]`` (early fusion)."""
    fusion: ClassVar[Literal["cross_attention", "concat"] | None] = None
    """How the two features meet (None: one feature only)."""
    residual: ClassVar[bool] = False
    """The residual around the cross-attention."""
    image_encoder: ClassVar[str | None] = None
    """``"resnet18"``, ``"vit"``, ``"multimae"``, ...: the image encoder's family."""
    point_encoder: ClassVar[str | None] = None
    """``"pointnet"``, ``"spunet"``, ...: the point encoder's family."""
    fixed: ClassVar[Mapping[str, Any]] = {}
    """Options the model pins: no other value is accepted."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, list):  # JSON gives lists
                object.__setattr__(self, f.name, value := tuple(value))
            if f.name in self.fixed and value != self.fixed[f.name]:
                raise ConfigError(
                    f"{f.name}: got {value!r}, but the {self.name!r} model fixes it at "
                    f"{self.fixed[f.name]!r}"
                )
            test, expected = CHECKS.get(f.name, (lambda v: True, ""))
            if not test(value):
                raise ConfigError(f"{f.name}: got {value!r}, expected {expected}")
        heads, width = getattr(self, "num_heads", None), getattr(self, "fusion_dim", None)
        if heads is not None and width % heads:
            raise ConfigError(f"num_heads: got {heads!r}, expected a divisor of fusion_dim={width}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The options this model has."""
        return tuple(f.name for f in fields(cls))

    def to_dict(self) -> dict[str, Any]:
        """The options, JSON-safe (tuples become lists)."""
        options = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in options.items()}


# ----------------------------------------------------------------------------- the registry
_REGISTRY: dict[str, type[EncoderConfig]] = {}

#: The entry-point group whose entries name an :class:`EncoderConfig` class each.
ENTRY_POINT_GROUP = "dipole_trl.models"
_plugins_loaded = False
_FROM_ENTRY_POINTS: list[str] = []


def register_model(cls: type[EncoderConfig]) -> type[EncoderConfig]:
    """Adds the model class ``cls`` (usable as a class decorator); a name already there is refused.

    Raises:
        TypeError: ``cls`` is no :class:`EncoderConfig` dataclass.
        ValueError: the name is registered, or the class has neither an image nor points.
    """
    is_model = isinstance(cls, type) and issubclass(cls, EncoderConfig)
    if not (is_model and dataclasses.is_dataclass(cls)):
        raise TypeError(f"register_model: got {cls!r}, expected an EncoderConfig dataclass")
    name = cls.__dict__.get("name")
    if not isinstance(name, str) or not isinstance(getattr(cls, "display_name", None), str):
        raise ValueError(
            f"register_model: {cls.__name__} needs its own `name` and a `display_name`"
        )
    if name in _REGISTRY:
        raise ValueError(f"register_model: {name!r} is registered already")
    if not (cls.rgb or cls.points):
        raise ValueError(f"register_model: {name!r} needs rgb = True or points = True")
    unknown = sorted(set(cls.fixed) - set(cls.field_names()))
    if unknown:
        raise ValueError(f"register_model: {name!r} fixes {unknown}, which are not its fields")
    _REGISTRY[name] = cls
    return cls


def unregister_model(name: str) -> None:
    """Removes ``name`` (a model registered by :func:`register_model`)."""
    if name not in _REGISTRY:
        raise KeyError(f"unregister_model: {name!r} is not registered; registered: {model_names()}")
    del _REGISTRY[name]


@contextmanager
def registered(cls: type[EncoderConfig]) -> Iterator[type[EncoderConfig]]:
    """Registers the model class ``cls`` inside the block only (tests, experiments)."""
    register_model(cls)
    try:
        yield cls
    finally:
        unregister_model(cls.name)


def _load_entry_points() -> None:
    """Registers every :data:`ENTRY_POINT_GROUP` entry once per process.

    Raises:
        TypeError: an entry that names something other than an EncoderConfig class.
        ValueError: an entry whose class carries another name than the entry's.
    """
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True  # before loading: an entry's module may import this one
    for entry in entry_points(group=ENTRY_POINT_GROUP):
        cls = entry.load()
        where = f"entry point {entry.name} = {entry.value!r} (group {ENTRY_POINT_GROUP!r})"
        if not (isinstance(cls, type) and issubclass(cls, EncoderConfig)):
            raise TypeError(f"{where}: got {type(cls).__name__}, expected an EncoderConfig class")
        if cls.name != entry.name:
            raise ValueError(f"{where}: the class is named {cls.name!r}, expected {entry.name!r}")
        if _REGISTRY.get(cls.name) is not cls:  # its module may have registered it on import
            register_model(cls)
        _FROM_ENTRY_POINTS.append(cls.name)


def model_class(name: str) -> type[EncoderConfig]:
    """The class of the model ``name``.

    Raises:
        ConfigError: an unknown name (the message lists the registered ones).
    """
    cls = _REGISTRY.get(name)
    if cls is None:
        _load_entry_points()
        cls = _REGISTRY.get(name)
    if cls is None:
        raise ConfigError(f"model: got {name!r}, expected one of {list(model_names())}")
    return cls


def model_names() -> tuple[str, ...]:
    """The registered names (entry points included), in table order."""
    _load_entry_points()
    return _in_table_order(_REGISTRY)


def process_wide_model_names() -> tuple[str, ...]:
    """The names a new process sees too: the built-in models and the entry points.

    A model registered by :func:`register_model` in this process only is not among them:
    the grid's cells and ``torchrun`` ranks would not know it.
    """
    _load_entry_points()
    return tuple(n for n in model_names() if n in MODEL_NAMES or n in _FROM_ENTRY_POINTS)


def _in_table_order(classes: Mapping[str, type[EncoderConfig]]) -> tuple[str, ...]:
    return tuple(sorted(classes, key=lambda n: (classes[n].table_order, n)))


# ----------------------------------------------------------------------------- the models
# A model is the parts it inherits, listed last part first (a dataclass orders its fields
# from the last base up): image, points, dropout, attention.
@register_model
@dataclass(frozen=True)
class DipoleConfig(Attention, Dropout, PointNet, ResNetImage, EncoderConfig):
    """RGB ResNet-18 + point-cloud PointNet, modality dropout, shared-latent cross-attention
    with a residual (the paper)."""

    name = "dipole"
    display_name = "DIPOLE"
    table_order = 0
    rgb = points = True
    image_encoder, point_encoder = "resnet18", "pointnet"
    fusion, residual = "cross_attention", True


@register_model
@dataclass(frozen=True)
class RgbResNet18Config(ResNetImage, EncoderConfig):
    """Diffusion Policy with the GroupNorm ResNet-18 (RGB only)."""

    name = "rgb_resnet18"
    display_name = "RGB_resnet18"
    table_order = 10
    rgb, image_encoder = True, "resnet18"


@register_model
@dataclass(frozen=True)
class RgbdResNet18Config(ResNetPool, DepthImage, EncoderConfig):
    """The GroupNorm ResNet-18 on RGB + metric depth (4 channels)."""

    name = "rgbd_resnet18"
    display_name = "RGBD_resnet18"
    table_order = 20
    rgb = depth = True
    image_encoder = "resnet18"


@register_model
@dataclass(frozen=True)
class RgbdViTConfig(DepthImage, EncoderConfig):
    """A timm ViT from scratch on RGB-D, CLS feature."""

    name = "rgbd_vit"
    display_name = "RGBD_ViT"
    table_order = 30
    rgb = depth = True
    image_encoder = "vit"
    vit_config: ViTConfig = "base"
    """``"base"`` (ViT-B/16, paper scale) or ``"cpu"`` (patch 8, width 192, 4 blocks)."""


@register_model
@dataclass(frozen=True)
class RgbdMultiMAEConfig(RgbdViTConfig):
    """MultiMAE (RGB and depth patch adapters, one shared ViT)."""

    name = "rgbd_multimae"
    display_name = "RGBD_MultiMAE"
    table_order = 40
    image_encoder = "multimae"


@register_model
@dataclass(frozen=True)
class PcDp3Config(PointNet, EncoderConfig):
    """DP3's PointNet (point cloud only)."""

    name = "pc_dp3"
    display_name = "PointCloud_DP3"
    table_order = 50
    points, point_encoder = True, "pointnet"
    point_feature_dim: int = 64
    """DP3's 64-d feature."""


@register_model
@dataclass(frozen=True)
class PcPonderV2Config(PointNet, EncoderConfig):
    """PonderV2's SpUNet over voxels, max-pooled (extra ``ponderv2``)."""

    name = "pc_ponderv2"
    display_name = "PointCloud_PonderV2"
    table_order = 60
    points, point_encoder = True, "spunet"
    spunet_config: SpUNetConfig = "ponderv2"
    """``"ponderv2"`` (PonderV2's SpUNet) or ``"cpu"``."""
    voxel_size: float = 0.005
    """Voxel edge in metres."""


@register_model
@dataclass(frozen=True)
class DipoleNoResidualConfig(DipoleConfig):
    """DIPOLE without the residual around the cross-attention."""

    name = "dipole_no_residual"
    display_name = "w/o Residual"
    table_order = 70
    residual = False


@register_model
@dataclass(frozen=True)
class DipoleNoDropoutConfig(Attention, PointNet, ResNetImage, EncoderConfig):
    """DIPOLE without modality dropout (Table 2): ``dropout_p`` is pinned at 0 (the inert
    module stays, so that its weights line up with DIPOLE's)."""

    name = "dipole_no_dropout"
    display_name = "w/o Dropout"
    table_order = 80
    rgb = points = True
    image_encoder, point_encoder = "resnet18", "pointnet"
    fusion, residual = "cross_attention", True
    fixed = {"dropout_p": 0.0}
    dropout_p: float = 0.0
    """Pinned: no modality is ever masked."""


@register_model
@dataclass(frozen=True)
class DipoleConcatConfig(Dropout, PointNet, ResNetImage, EncoderConfig):
    """Modality dropout, then the two features concatenated (no attention)."""

    name = "dipole_concat"
    display_name = "attention -> concat"
    table_order = 90
    rgb = points = True
    image_encoder, point_encoder = "resnet18", "pointnet"
    fusion = "concat"


@register_model
@dataclass(frozen=True)
class DipoleEarlyFusionConfig(PointNet, EncoderConfig):
    """One PointNet over coloured points ``[x, y, z, r, g, b]``: RGB joins the geometry at
    the encoder's input."""

    name = "dipole_early_fusion"
    display_name = "attention -> early fusion"
    table_order = 100
    points = point_color = True
    point_encoder = "pointnet"


#: The models this package ships (a snapshot; :func:`model_names` sees registrations too).
MODEL_NAMES: tuple[str, ...] = _in_table_order(_REGISTRY)  # before any entry point
