"""``PolicyConfig``: every option of a policy, typed and documented once; the paper's Table S1.

The dataclass defaults *are* the paper's Table S1 (the only place it is written down).
Each name of :func:`~dipole_trl.policy.make_policy` is a function of the config,
:meth:`PolicyConfig.for_model`; options that depend on the model default to ``None``,
which ``__post_init__`` resolves to that model's value (its entry in the model registry,
:mod:`dipole_trl.models`, the one place a model is described), and an option the model
pins or does not have is refused by name::

    PolicyConfig.for_model("pc_dp3")                       point_feature_dim 64, no dropout
    PolicyConfig.for_model("dipole_no_dropout", dropout_p=0.5)   ValueError: dropout_p ...
    PolicyConfig.for_model("dipole_early_fusion", num_heads=4)   ValueError: num_heads ...

The data window (``To``, ``T``, ``Ta``) lives here and nowhere else: the demonstration
buffer and the evaluation read :attr:`PolicyConfig.window`. The observation layout
(``image_size``, ``num_points``) also lives here: the envs render and sample at it; the
networks themselves take any number of points.

A config is a plain dict away (:meth:`to_dict` / :meth:`from_dict`, JSON-safe) and is
stored in every checkpoint.

Examples:
    >>> from dipole_trl.configs.policy import PolicyConfig
    >>> cfg = PolicyConfig.for_model("dipole", image_size=64, num_points=256)
    >>> cfg.window
    DataWindow(n_obs_steps=3, horizon=8, n_action_steps=4)
    >>> PolicyConfig.from_dict(cfg.to_dict()) == cfg
    True
    >>> PolicyConfig.for_model("pc_dp3").point_feature_dim, PolicyConfig.for_model("pc_dp3").dropout_p
    (64, None)
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Literal, NamedTuple, get_args

from dipole_trl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_PRED_KEY,
    DEPTH_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)
from dipole_trl.models import BUILTIN_MODEL_NAMES, MODEL_FIELDS, ModelSpec, model_spec

__all__ = ["DataWindow", "ModelName", "MODEL_NAMES", "PolicyConfig", "ConfigError"]

#: A ``make_policy`` name: one of :func:`dipole_trl.models.model_names` (the built-in
#: ones are :data:`MODEL_NAMES`; :func:`dipole_trl.models.register_model` adds more).
ModelName = str
MODEL_NAMES: tuple[str, ...] = BUILTIN_MODEL_NAMES
SamplerName = Literal["ddpm", "ddim"]
Granularity = Literal["step", "sample"]
ViTConfig = Literal["base", "cpu"]
SpUNetConfig = Literal["ponderv2", "cpu"]


class ConfigError(ValueError):
    """A config field with a value it cannot take; the message names the field."""


class DataWindow(NamedTuple):
    """The timing of a sample (``policy.py`` draws the diagram): ``To``, ``T``, ``Ta``."""

    n_obs_steps: int
    horizon: int
    n_action_steps: int



@dataclass(frozen=True)
class PolicyConfig:
    """Every option of a DIPOLE policy or baseline; the defaults are the paper's Table S1.

    Fields marked *model-dependent* default to ``None``: the model's own value. A model
    that pins such a field (``dipole_no_dropout``: ``dropout_p = 0``) or does not have it
    (``pc_dp3``: no RGB, no dropout, no fusion) refuses any other value, naming it.
    """

    model: ModelName = "dipole"
    """Which policy: DIPOLE, one of its ablations, or a single-modality baseline."""
    action_dim: int = 9
    """``Da``: end-effector position 3 + quaternion 4 + fingers 2 on the benchmark."""
    proprio_dim: int = 9
    """``Dp``: proprioception channels."""
    # -- observation layout (what the envs render and the buffer stores)
    image_size: int = 256
    """Side of the square RGB(-D) frames, pixels."""
    num_points: int = 4096
    """Points per cloud after farthest point sampling (the encoders take any number)."""
    # -- timing (the data window)
    n_obs_steps: int = 3
    """``To``: observation history."""
    horizon: int = 8
    """``T``: predicted action chunk; divisible by ``2 ** (len(down_dims) - 1)``."""
    n_action_steps: int = 4
    """``Ta``: actions executed per chunk; ``To - 1 + Ta <= T``."""
    # -- encoders
    rgb_in_channels: int | None = None
    """Model-dependent: input channels of the ResNet-18 (3)."""
    rgb_pool: Literal["avg", "spatial_softmax"] | None = None
    """Model-dependent (models with a ResNet-18): ``"avg"``, the paper's global average
    pooling (the default), or ``"spatial_softmax"``, Diffusion Policy's 32 keypoints."""
    crop_size: int | None = None
    """Model-dependent (models with an image): Diffusion Policy's augmentation, a random
    ``crop_size`` square of each frame in training and the centred one at inference
    (``modules/crop.py``); 0, the default: no crop (the paper is silent on augmentation)."""
    point_feature_dim: int | None = None
    """Model-dependent: PointNet output (128; DP3's 64 for ``pc_dp3``)."""
    proprio_feature_dim: int = 64
    """Proprioception MLP output."""
    proprio_noise: float = 0.0
    """Training-time augmentation: the std of Gaussian noise added to the normalized
    proprioception (``[-1, 1]`` units) in train mode, never at inference; 0, the default:
    none (the paper is silent on augmentation; docs/policy.md, "Proprioception noise")."""
    # -- the baselines' own encoders (modules/baselines.py)
    max_depth: float | None = None
    """Model-dependent (RGB-D baselines): metres mapped to +1 by the depth normalization (3.0)."""
    vit_config: ViTConfig | None = None
    """Model-dependent (``rgbd_vit``, ``rgbd_multimae``): ``"base"`` (ViT-B/16, paper scale)
    or ``"cpu"`` (patch 8, width 192, 4 blocks)."""
    spunet_config: SpUNetConfig | None = None
    """Model-dependent (``pc_ponderv2``): ``"ponderv2"`` (PonderV2's SpUNet) or ``"cpu"``."""
    voxel_size: float | None = None
    """Model-dependent (``pc_ponderv2``): voxel edge in metres (0.005)."""
    # -- modality dropout (Algorithm 1)
    dropout_p: float | None = None
    """Model-dependent: probability of masking each of RGB / point cloud (0.2; 0 for
    ``dipole_no_dropout``)."""
    dropout_granularity: Granularity | None = None
    """Model-dependent: ``"step"``, one draw per batch (Algorithm 1), or ``"sample"``,
    one per batch element."""
    dropout_keep_one: bool | None = None
    """Model-dependent: never mask both modalities in one draw (False: Eq. 2 allows it)."""
    # -- fusion
    fusion_dim: int | None = None
    """Model-dependent: shared latent width of the cross-attention (256)."""
    num_heads: int | None = None
    """Model-dependent: attention heads (8); divides ``fusion_dim``."""
    # -- diffusion head (Diffusion Policy's conditional 1D U-Net)
    down_dims: tuple[int, ...] = (256, 512, 1024)
    """U-Net channels per level."""
    kernel_size: int = 5
    """U-Net convolution kernel."""
    n_groups: int = 8
    """GroupNorm groups of the U-Net."""
    diffusion_step_embed_dim: int = 128
    """Sinusoidal step embedding width."""
    num_train_timesteps: int = 100
    """DDPM training steps (squaredcos_cap_v2 betas)."""
    sampler: SamplerName = "ddpm"
    """Inference sampler; can be changed after training (:meth:`with_sampler`)."""
    num_inference_steps: int = 100
    """Denoising steps at inference; at most ``num_train_timesteps``."""
    # -- keys (defaults of dipole_trl.keys)
    rgb_key: str | tuple[str, ...] = RGB_KEY
    point_cloud_key: str | tuple[str, ...] = POINT_CLOUD_KEY
    point_color_key: str | tuple[str, ...] = POINT_COLOR_KEY
    proprio_key: str | tuple[str, ...] = PROPRIO_KEY
    depth_key: str | tuple[str, ...] = DEPTH_KEY
    """The keys read and written (a string or a nested key); depth by the RGB-D baselines."""
    action_pred_key: str | tuple[str, ...] = ACTION_PRED_KEY
    action_chunk_key: str | tuple[str, ...] = ACTION_CHUNK_KEY

    # ------------------------------------------------------------------ derived
    @property
    def spec(self) -> ModelSpec:
        """The model's registry entry (:mod:`dipole_trl.models`)."""
        return model_spec(self.model)

    @property
    def uses_rgb(self) -> bool:
        """The model has an RGB encoder."""
        return self.spec.rgb

    @property
    def uses_points(self) -> bool:
        """The model has a point-cloud encoder."""
        return self.spec.points

    @property
    def uses_depth(self) -> bool:
        """The image is RGB-D: the depth map joins it as a fourth channel."""
        return self.spec.depth

    @property
    def uses_point_color(self) -> bool:
        """The point encoder reads ``[x, y, z, r, g, b]`` (early fusion)."""
        return self.spec.point_color

    @property
    def fusion(self) -> str | None:
        """``"cross_attention"``, ``"concat"`` or ``None`` (one feature only)."""
        return self.spec.fusion

    @property
    def fusion_residual(self) -> bool:
        """The residual around the cross-attention (off in ``dipole_no_residual``)."""
        return self.spec.residual

    @property
    def observation_keys(self) -> tuple:
        """The observations the policy reads (its ``in_keys``), in that order."""
        keys = [self.rgb_key] if self.uses_rgb else []
        if self.uses_depth:
            keys.append(self.depth_key)
        if self.uses_points:
            keys.append(self.point_cloud_key)
            if self.uses_point_color:
                keys.append(self.point_color_key)
        return (*keys, self.proprio_key)

    @property
    def window(self) -> DataWindow:
        """``(n_obs_steps, horizon, n_action_steps)``: what the buffer and the evaluation read."""
        return DataWindow(self.n_obs_steps, self.horizon, self.n_action_steps)

    # ------------------------------------------------------------------ building
    @classmethod
    def for_model(cls, model: str = "dipole", **overrides: Any) -> PolicyConfig:
        """The config of a ``make_policy`` name with ``overrides`` (Table S1 elsewhere).

        Raises:
            ConfigError: an unknown model or field, or a value the model cannot take.
        """
        try:
            model_spec(model)
        except ValueError as err:
            raise ConfigError(str(err)) from None
        names = {f.name for f in fields(cls)} - {"model"}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ConfigError(
                f"unknown PolicyConfig fields {unknown}; valid fields: {sorted(names)}"
            )
        return cls(model=model, **overrides)

    def replace(self, **changes: Any) -> PolicyConfig:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    def with_sampler(
        self, sampler: SamplerName | None = None, num_inference_steps: int | None = None
    ) -> PolicyConfig:
        """The same policy with another inference sampler / number of steps."""
        return self.replace(
            sampler=sampler or self.sampler,
            num_inference_steps=num_inference_steps or self.num_inference_steps,
        )

    # ------------------------------------------------------------------ (de)serialization
    def to_dict(self) -> dict[str, Any]:
        """Plain containers only (tuples become lists): JSON and ``weights_only`` safe."""
        return {
            f.name: list(v) if isinstance(v, tuple) else v
            for f in fields(self)
            for v in (getattr(self, f.name),)
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PolicyConfig:
        """Inverse of :meth:`to_dict`; an unknown key is refused by name."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"PolicyConfig.from_dict: got {type(data).__name__}, expected a dict")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(
                f"unknown PolicyConfig fields {unknown}; valid fields: {sorted(names)}"
            )
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_json(cls, text: str) -> PolicyConfig:
        return cls.from_dict(json.loads(text))

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        try:
            spec = model_spec(self.model)
        except ValueError as err:
            raise ConfigError(str(err)) from None
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        for name in (
            "rgb_key",
            "point_cloud_key",
            "point_color_key",
            "proprio_key",
            "action_pred_key",
            "action_chunk_key",
            "depth_key",
            "down_dims",
        ):
            value = getattr(self, name)
            if isinstance(value, list):
                set_(name, tuple(value))

        # the model-dependent fields, resolved here once from the model's registry entry
        for name in MODEL_FIELDS:
            value = getattr(self, name)
            if name in spec.fixed:
                if value is not None and value != spec.fixed[name]:
                    raise ConfigError(
                        f"{name}: got {value!r}, but the {self.model!r} model fixes it at "
                        f"{spec.fixed[name]!r}"
                    )
                set_(name, spec.fixed[name])
            elif name in spec.defaults:
                if value is None:
                    set_(name, spec.defaults[name])
            elif value is not None:
                raise ConfigError(
                    f"{name}: got {value!r}, but the {self.model!r} model has no such option "
                    "(leave it unset)"
                )
        self._check_values()

    def _check_values(self) -> None:
        def need(ok: bool, name: str, expected: str) -> None:
            if not ok:
                raise ConfigError(f"{name}: got {getattr(self, name)!r}, expected {expected}")

        for name in (
            "action_dim",
            "proprio_dim",
            "image_size",
            "num_points",
            "n_obs_steps",
            "horizon",
            "n_action_steps",
            "proprio_feature_dim",
            "kernel_size",
            "n_groups",
            "diffusion_step_embed_dim",
            "num_train_timesteps",
            "num_inference_steps",
        ):
            value = getattr(self, name)
            need(
                isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                name,
                "an integer >= 1",
            )
        for name in ("rgb_in_channels", "point_feature_dim", "fusion_dim", "num_heads"):
            value = getattr(self, name)
            need(value is None or (isinstance(value, int) and value >= 1), name, "an integer >= 1")
        need(
            self.crop_size is None
            or (isinstance(self.crop_size, int) and 0 <= self.crop_size <= self.image_size),
            "crop_size",
            f"0 (no crop) or an integer in [1, image_size={self.image_size}]",
        )
        need(
            isinstance(self.proprio_noise, (int, float))
            and not isinstance(self.proprio_noise, bool)
            and 0.0 <= float(self.proprio_noise) < float("inf"),
            "proprio_noise",
            "a finite number >= 0 (0: no noise)",
        )
        if self.crop_size and self.spec.rgb and self.spec.image_encoder == "resnet18":
            need(  # the ResNet-18's five stride-2 stages need 32 px
                self.crop_size >= 32,
                "crop_size",
                f"0 (no crop) or >= 32 (the {self.model!r} model's ResNet-18 needs 32 x 32 px)",
            )
        if not self.crop_size and self.spec.rgb and self.spec.image_encoder == "resnet18":
            need(  # the image goes to the ResNet-18 uncropped
                self.image_size >= 32,
                "image_size",
                f">= 32 (the {self.model!r} model's ResNet-18 needs 32 x 32 px)",
            )
        need(
            self.rgb_pool in (None, "avg", "spatial_softmax"),
            "rgb_pool",
            "'avg' (the paper) or 'spatial_softmax'",
        )
        need(self.sampler in get_args(SamplerName), "sampler", f"one of {get_args(SamplerName)}")
        need(
            self.dropout_granularity in (None, *get_args(Granularity)),
            "dropout_granularity",
            f"one of {get_args(Granularity)}",
        )
        need(
            self.dropout_p is None or 0.0 <= float(self.dropout_p) < 1.0,
            "dropout_p",
            "a probability in [0, 1)",
        )
        need(self.dropout_keep_one in (None, True, False), "dropout_keep_one", "a bool")
        need(
            self.vit_config in (None, *get_args(ViTConfig)),
            "vit_config",
            f"one of {get_args(ViTConfig)}",
        )
        need(
            self.spunet_config in (None, *get_args(SpUNetConfig)),
            "spunet_config",
            f"one of {get_args(SpUNetConfig)}",
        )
        for name in ("max_depth", "voxel_size"):
            value = getattr(self, name)
            ok = value is None or (isinstance(value, (int, float)) and value > 0)
            need(ok, name, "a length > 0 (metres)")
        need(
            self.num_inference_steps <= self.num_train_timesteps,
            "num_inference_steps",
            f"at most num_train_timesteps={self.num_train_timesteps}",
        )
        need(
            len(self.down_dims) >= 1 and all(isinstance(d, int) and d >= 1 for d in self.down_dims),
            "down_dims",
            "a non-empty tuple of positive integers",
        )
        need(
            self.n_obs_steps - 1 + self.n_action_steps <= self.horizon,
            "n_action_steps",
            f"n_obs_steps - 1 + n_action_steps <= horizon (n_obs_steps={self.n_obs_steps}, "
            f"horizon={self.horizon})",
        )
        multiple = 2 ** (len(self.down_dims) - 1)
        need(
            self.horizon % multiple == 0,
            "horizon",
            f"a multiple of {multiple} (the U-Net halves it {len(self.down_dims) - 1} times)",
        )
        if self.num_heads is not None:
            need(
                self.fusion_dim % self.num_heads == 0,
                "num_heads",
                f"a divisor of fusion_dim={self.fusion_dim}",
            )
        for name in (
            "rgb_key",
            "point_cloud_key",
            "point_color_key",
            "proprio_key",
            "action_pred_key",
            "action_chunk_key",
            "depth_key",
        ):
            value = getattr(self, name)
            nested = isinstance(value, tuple) and value and all(isinstance(k, str) for k in value)
            need(isinstance(value, str) or nested, name, "a key: a string or a tuple of strings")
