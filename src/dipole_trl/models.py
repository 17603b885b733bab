"""The model registry: each ``make_policy`` name is one :class:`ModelSpec`, written once.

An entry says what the model is made of (its encoders and fusion), which
model-dependent :class:`~dipole_trl.configs.policy.PolicyConfig` fields it has and their
defaults (the paper's Table S1 for that model), which it pins, how its observation
encoder is built, its display name (the paper's column) and its place in the result
tables. :class:`~dipole_trl.configs.policy.PolicyConfig`, :func:`~dipole_trl.policy.make_policy`,
:mod:`dipole_trl.experiments.tables` and :mod:`dipole_trl.experiments.paper` read it;
nothing else lists models. A new model is one :func:`register_model` call::

    register_model(ModelSpec("my_model", display_name="Mine", points=True,
                             defaults={"point_feature_dim": 32}, build_encoder=my_builder))
    make_policy("my_model", action_dim=9, proprio_dim=9)

A model that must reach other processes (the grid's cells, ``torchrun`` ranks, an
evaluation of its checkpoint) is published as an entry point of the group
:data:`ENTRY_POINT_GROUP` in its package's metadata, naming the :class:`ModelSpec`::

    [project.entry-points."dipole_trl.models"]
    my_model = "my_package.models:MY_MODEL"

The registry loads that group the first time a name is looked up or listed, in every
process, so ``python -m dipole_trl.train --model my_model`` and the grid accept it.

Model-dependent fields (:data:`MODEL_FIELDS`) default to ``None`` in the config; the
entry's ``defaults`` fill them, its ``fixed`` values are the only ones accepted, and a
field in neither is refused (the model has no such option).

Examples:
    >>> model_spec("pc_dp3").defaults
    {'point_feature_dim': 64}
    >>> model_spec("dipole_no_dropout").fixed
    {'dropout_p': 0.0}
    >>> model_names()[:3]
    ('dipole', 'rgb_resnet18', 'rgbd_resnet18')
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any, Literal

from dipole_trl.modules.baselines import build_observation_encoder
from dipole_trl.modules.condition import ObservationEncoder
from dipole_trl.modules.encoders import PointNetEncoder, ProprioEncoder, ResNet18Encoder
from dipole_trl.modules.fusion import ConcatFusion, ModalityDropout, SharedLatentCrossAttention

if TYPE_CHECKING:  # the config reads this module; the builders only take one
    from dipole_trl.configs.policy import PolicyConfig

__all__ = [
    "BUILTIN_MODEL_NAMES",
    "ENTRY_POINT_GROUP",
    "MODEL_FIELDS",
    "ModelSpec",
    "model_names",
    "model_spec",
    "process_wide_model_names",
    "register_model",
    "registered",
    "unregister_model",
]

#: The PolicyConfig fields whose value depends on the model (``None`` until resolved).
MODEL_FIELDS: tuple[str, ...] = (
    "rgb_in_channels",
    "crop_size",
    "rgb_pool",
    "point_feature_dim",
    "max_depth",
    "vit_config",
    "spunet_config",
    "voxel_size",
    "dropout_p",
    "dropout_granularity",
    "dropout_keep_one",
    "fusion_dim",
    "num_heads",
)


@dataclass(frozen=True)
class ModelSpec:
    """One model: its parts, its model-dependent options, its builder and its names."""

    name: str
    """The ``make_policy`` name."""
    display_name: str
    """The paper's column name (the tables' header)."""
    build_encoder: Callable[[PolicyConfig], ObservationEncoder] = field(repr=False)
    """``config -> observation encoder`` (the U-Net and schedule are shared)."""
    rgb: bool = False
    """Has an image encoder (``image_encoder``)."""
    points: bool = False
    """Has a point-cloud encoder (``point_encoder``)."""
    depth: bool = False
    """The image is RGB-D: metric depth joins it as a 4th channel."""
    point_color: bool = False
    """The point encoder reads ``[x, y, z, r, g, b]`` (early fusion)."""
    fusion: Literal["cross_attention", "concat"] | None = None
    """How the two features meet (None: one feature only)."""
    residual: bool = False
    """The residual around the cross-attention."""
    image_encoder: str | None = None
    """``"resnet18"``, ``"vit"``, ``"multimae"``, ...: the image encoder's family."""
    point_encoder: str | None = None
    """``"pointnet"``, ``"spunet"``, ...: the point encoder's family."""
    defaults: Mapping[str, Any] = field(default_factory=dict)
    """Model-dependent fields the model has, with their default values."""
    fixed: Mapping[str, Any] = field(default_factory=dict)
    """Model-dependent fields the model pins: no other value is accepted."""
    table_order: int = 1000
    """Column order in the result tables (lower first; ties by name)."""

    def __post_init__(self) -> None:
        unknown = sorted((set(self.defaults) | set(self.fixed)) - set(MODEL_FIELDS))
        if unknown:
            raise ValueError(
                f"ModelSpec {self.name!r}: {unknown} are not model-dependent fields; "
                f"those are {list(MODEL_FIELDS)}"
            )
        if not (self.rgb or self.points):
            raise ValueError(f"ModelSpec {self.name!r}: needs rgb=True or points=True")


# ----------------------------------------------------------------------------- builders
def _build_dipole_family(cfg: PolicyConfig) -> ObservationEncoder:
    """ResNet-18 and / or PointNet, modality dropout and a fusion (DIPOLE and its ablations)."""
    spec = model_spec(cfg.model)
    rgb_encoder = point_encoder = dropout = fusion = None
    if spec.rgb:
        rgb_encoder = ResNet18Encoder(in_channels=cfg.rgb_in_channels, pool=cfg.rgb_pool)
    if spec.points:
        in_channels = 6 if spec.point_color else 3
        point_encoder = PointNetEncoder(in_channels=in_channels, out_dim=cfg.point_feature_dim)
    if spec.fusion is not None:
        # dipole_no_dropout keeps the (inert, p = 0) module so that its weights line up
        dropout = ModalityDropout(
            cfg.dropout_p,
            granularity=cfg.dropout_granularity or "step",
            keep_one=bool(cfg.dropout_keep_one),
        )
        if spec.fusion == "concat":
            fusion = ConcatFusion(rgb_encoder.out_dim, cfg.point_feature_dim)
        else:
            fusion = SharedLatentCrossAttention(
                rgb_encoder.out_dim,
                cfg.point_feature_dim,
                cfg.fusion_dim,
                cfg.num_heads,
                residual=spec.residual,
            )
    return ObservationEncoder(
        ProprioEncoder(cfg.proprio_dim, cfg.proprio_feature_dim),
        rgb_encoder=rgb_encoder,
        point_encoder=point_encoder,
        dropout=dropout,
        fusion=fusion,
    )


def _build_baseline(cfg: PolicyConfig) -> ObservationEncoder:
    """The paper's baselines with their own encoders (:mod:`dipole_trl.modules.baselines`)."""
    options = {
        name: getattr(cfg, name)
        for name in (
            "max_depth", "rgb_pool", "vit_config", "spunet_config", "voxel_size", "point_feature_dim"
        )
        if getattr(cfg, name) is not None  # the options the model has, resolved by the config
    }
    return build_observation_encoder(
        cfg.model,
        proprio_dim=cfg.proprio_dim,
        image_size=cfg.crop_size or cfg.image_size,  # what the encoder sees
        proprio_feature_dim=cfg.proprio_feature_dim,
        **options,
    )


# ----------------------------------------------------------------------------- entries
# Table S1's model-dependent values, grouped by the part that has them
_IMAGE = {"rgb_in_channels": 3, "crop_size": 0, "rgb_pool": "avg"}
_RGBD = {"crop_size": 0, "max_depth": 3.0}
_POINTS = {"point_feature_dim": 128}  # DIPOLE's PointNet; DP3's is 64
_DROPOUT = {"dropout_p": 0.2, "dropout_granularity": "step", "dropout_keep_one": False}
_ATTENTION = {"fusion_dim": 256, "num_heads": 8}

_REGISTRY: dict[str, ModelSpec] = {}

#: The entry-point group whose entries name a :class:`ModelSpec` each (``name = "module:SPEC"``).
ENTRY_POINT_GROUP = "dipole_trl.models"
_plugins_loaded = False
_FROM_ENTRY_POINTS: list[str] = []


def _load_entry_points() -> None:
    """Registers every :data:`ENTRY_POINT_GROUP` entry once per process.

    Raises:
        TypeError: an entry that names something other than a ModelSpec.
        ValueError: an entry whose spec carries another name than the entry's.
    """
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True  # before loading: an entry's module may import this one
    for entry in entry_points(group=ENTRY_POINT_GROUP):
        spec = entry.load()
        where = f"entry point {entry.name} = {entry.value!r} (group {ENTRY_POINT_GROUP!r})"
        if not isinstance(spec, ModelSpec):
            raise TypeError(f"{where}: got {type(spec).__name__}, expected a ModelSpec")
        if spec.name != entry.name:
            raise ValueError(f"{where}: the ModelSpec is named {spec.name!r}, expected {entry.name!r}")
        if _REGISTRY.get(spec.name) is not spec:  # its module may have registered it on import
            register_model(spec)
        _FROM_ENTRY_POINTS.append(spec.name)


def register_model(spec: ModelSpec) -> ModelSpec:
    """Adds ``spec`` to the registry; a name already there is refused.

    Raises:
        ValueError: the name is registered.
    """
    if not isinstance(spec, ModelSpec):
        raise TypeError(f"register_model: got {type(spec).__name__}, expected a ModelSpec")
    if spec.name in _REGISTRY:
        raise ValueError(f"register_model: {spec.name!r} is registered already")
    _REGISTRY[spec.name] = spec
    return spec


def unregister_model(name: str) -> None:
    """Removes ``name`` (a model registered by :func:`register_model`)."""
    if name not in _REGISTRY:
        raise KeyError(f"unregister_model: {name!r} is not registered; registered: {model_names()}")
    del _REGISTRY[name]


@contextmanager
def registered(spec: ModelSpec) -> Iterator[ModelSpec]:
    """Registers ``spec`` inside the block only (tests, experiments)."""
    register_model(spec)
    try:
        yield spec
    finally:
        unregister_model(spec.name)


def model_spec(name: str) -> ModelSpec:
    """The entry of ``name``.

    Raises:
        ValueError: an unknown name (the message lists the registered ones).
    """
    spec = _REGISTRY.get(name)
    if spec is None:
        _load_entry_points()
        spec = _REGISTRY.get(name)
    if spec is None:
        raise ValueError(f"model: got {name!r}, expected one of {list(model_names())}")
    return spec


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
    return tuple(n for n in model_names() if n in BUILTIN_MODEL_NAMES or n in _FROM_ENTRY_POINTS)


def _in_table_order(names: Mapping[str, ModelSpec]) -> tuple[str, ...]:
    return tuple(sorted(names, key=lambda n: (names[n].table_order, n)))


def _builtin(name: str, display_name: str, order: int, **kwargs: Any) -> None:
    register_model(
        ModelSpec(name, display_name, kwargs.pop("build_encoder", _build_dipole_family),
                  table_order=order, **kwargs)
    )


_dipole = dict(rgb=True, points=True, image_encoder="resnet18", point_encoder="pointnet")
_builtin(
    "dipole", "DIPOLE", 0, **_dipole, fusion="cross_attention", residual=True,
    defaults={**_IMAGE, **_POINTS, **_DROPOUT, **_ATTENTION},
)
_builtin(
    "rgb_resnet18", "RGB_resnet18", 10, rgb=True, image_encoder="resnet18", defaults=_IMAGE
)
_builtin(
    "rgbd_resnet18", "RGBD_resnet18", 20, rgb=True, depth=True, image_encoder="resnet18",
    defaults={**_RGBD, "rgb_pool": "avg"}, build_encoder=_build_baseline,
)
_builtin(
    "rgbd_vit", "RGBD_ViT", 30, rgb=True, depth=True, image_encoder="vit",
    defaults={**_RGBD, "vit_config": "base"}, build_encoder=_build_baseline,
)
_builtin(
    "rgbd_multimae", "RGBD_MultiMAE", 40, rgb=True, depth=True, image_encoder="multimae",
    defaults={**_RGBD, "vit_config": "base"}, build_encoder=_build_baseline,
)
_builtin(
    "pc_dp3", "PointCloud_DP3", 50, points=True, point_encoder="pointnet",
    defaults={"point_feature_dim": 64},  # DP3's 64-d feature
)
_builtin(
    "pc_ponderv2", "PointCloud_PonderV2", 60, points=True, point_encoder="spunet",
    defaults={**_POINTS, "spunet_config": "ponderv2", "voxel_size": 0.005},
    build_encoder=_build_baseline,
)
_builtin(
    "dipole_no_residual", "w/o Residual", 70, **_dipole, fusion="cross_attention",
    defaults={**_IMAGE, **_POINTS, **_DROPOUT, **_ATTENTION},
)
_builtin(
    "dipole_no_dropout", "w/o Dropout", 80, **_dipole, fusion="cross_attention", residual=True,
    defaults={**_IMAGE, **_POINTS, **_ATTENTION}, fixed={"dropout_p": 0.0},
)
_builtin(
    "dipole_concat", "attention -> concat", 90, **_dipole, fusion="concat",
    defaults={**_IMAGE, **_POINTS, **_DROPOUT},
)
_builtin(
    "dipole_early_fusion", "attention -> early fusion", 100, points=True, point_color=True,
    point_encoder="pointnet", defaults=_POINTS,
)

#: The models this package ships (a snapshot; :func:`model_names` sees registrations too).
BUILTIN_MODEL_NAMES: tuple[str, ...] = _in_table_order(_REGISTRY)  # before any entry point
del _builtin, _dipole
