"""``PolicyConfig``: every option of a policy, typed and documented once; the paper's Table S1.

The dataclass defaults *are* the paper's Table S1 (the only place it is written down):
the options every model shares (sizes, the data window, the proprioception MLP, the
diffusion head, the keys) here, and the observation encoder's own options in the
model's class (:mod:`dipole_trl.configs.encoders`), held whole in :attr:`PolicyConfig.encoder`.
:meth:`PolicyConfig.for_model` takes both kinds flat and refuses by name an option the
model pins or does not have::

    PolicyConfig.for_model("pc_dp3")                       point_feature_dim 64, no dropout
    PolicyConfig.for_model("dipole_no_dropout", dropout_p=0.5)   ConfigError: dropout_p ...
    PolicyConfig.for_model("dipole_early_fusion", num_heads=4)   ConfigError: num_heads ...

The data window (``To``, ``T``, ``Ta``) lives here and nowhere else: the demonstration
buffer and the evaluation read :attr:`PolicyConfig.window`. The observation layout
(``image_size``, ``num_points``) also lives here: the envs render and sample at it; the
networks themselves take any number of points.

A config is a flat plain dict away (:meth:`to_dict` / :meth:`from_dict`, JSON-safe: the
shared options, ``model`` and the model's own options side by side) and is stored in
every checkpoint; a dict of the older flat form, with ``None`` for the options a model
lacked, reads the same. This module imports no torch.

Examples:
    >>> from dipole_trl.configs.policy import PolicyConfig
    >>> cfg = PolicyConfig.for_model("dipole", image_size=64, num_points=256)
    >>> cfg.window
    DataWindow(n_obs_steps=3, horizon=8, n_action_steps=4)
    >>> PolicyConfig.from_dict(cfg.to_dict()) == cfg
    True
    >>> PolicyConfig.for_model("pc_dp3").encoder
    PcDp3Config(point_feature_dim=64)
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal, NamedTuple, get_args

from dipole_trl.configs.encoders import (
    MODEL_NAMES,
    DipoleConfig,
    EncoderConfig,
    ModelName,
    model_class,
)
from dipole_trl.configs.errors import ConfigError
from dipole_trl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_PRED_KEY,
    DEPTH_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)

__all__ = ["DataWindow", "ModelName", "MODEL_NAMES", "PolicyConfig", "ConfigError"]

SamplerName = Literal["ddpm", "ddim"]
#: The model-dependent fields of the flat configs that checkpoints and ``results.json``
#: files written before the model classes hold (``None`` where the model lacked one).
LEGACY_MODEL_FIELDS: tuple[str, ...] = (
    "rgb_in_channels", "crop_size", "rgb_pool", "point_feature_dim", "max_depth",
    "vit_config", "spunet_config", "voxel_size", "dropout_p", "dropout_granularity",
    "dropout_keep_one", "fusion_dim", "num_heads",
)  # fmt: skip


class DataWindow(NamedTuple):
    """The timing of a sample (``policy.py`` draws the diagram): ``To``, ``T``, ``Ta``."""

    n_obs_steps: int
    horizon: int
    n_action_steps: int


@dataclass(frozen=True)
class PolicyConfig:
    """Every option of a DIPOLE policy or baseline; the defaults are the paper's Table S1.

    Build one with :meth:`for_model` (``model`` and ``encoder`` must agree: the encoder
    is the model's class).
    """

    model: ModelName = "dipole"
    """Which policy: DIPOLE, one of its ablations, or a single-modality baseline."""
    encoder: EncoderConfig = field(default_factory=DipoleConfig)
    """The model's own options: an instance of its class (:mod:`dipole_trl.configs.encoders`)."""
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
    # -- proprioception (every model's MLP)
    proprio_feature_dim: int = 64
    """Proprioception MLP output."""
    proprio_noise: float = 0.0
    """Training-time augmentation: the std of Gaussian noise added to the normalized
    proprioception (``[-1, 1]`` units) in train mode, never at inference; 0, the default:
    none (the paper is silent on augmentation; docs/policy.md, "Proprioception noise")."""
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
    def uses_rgb(self) -> bool:
        """The model has an image encoder."""
        return self.encoder.rgb

    @property
    def uses_points(self) -> bool:
        """The model has a point-cloud encoder."""
        return self.encoder.points

    @property
    def uses_depth(self) -> bool:
        """The image is RGB-D: the depth map joins it as a fourth channel."""
        return self.encoder.depth

    @property
    def uses_point_color(self) -> bool:
        """The point encoder reads ``[x, y, z, r, g, b]`` (early fusion)."""
        return self.encoder.point_color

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
        """The config of a ``make_policy`` name with ``overrides``, shared options and the
        model's own alike (Table S1 elsewhere).

        Raises:
            ConfigError: an unknown model or field, or a value the model cannot take.
        """
        encoder_cls = model_class(model)
        shared, own = _split(encoder_cls, overrides)
        return cls(model=model, encoder=encoder_cls(**own), **shared)

    def replace(self, **changes: Any) -> PolicyConfig:
        """A copy with ``changes``, shared options and the model's own alike (validated
        again); a new ``model`` starts from that model's defaults."""
        model = changes.pop("model", self.model)
        if model != self.model:
            return PolicyConfig.for_model(model, **{**self._shared(), **changes})
        shared, own = _split(type(self.encoder), changes)
        return dataclasses.replace(self, encoder=dataclasses.replace(self.encoder, **own), **shared)

    def with_sampler(
        self, sampler: SamplerName | None = None, num_inference_steps: int | None = None
    ) -> PolicyConfig:
        """The same policy with another inference sampler / number of steps."""
        return self.replace(
            sampler=sampler or self.sampler,
            num_inference_steps=num_inference_steps or self.num_inference_steps,
        )

    def _shared(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name in _SHARED}

    # ------------------------------------------------------------------ (de)serialization
    def to_dict(self) -> dict[str, Any]:
        """One flat dict of plain containers (tuples become lists): ``model``, the shared
        options and the model's own. JSON and ``weights_only`` safe."""
        shared = {k: list(v) if isinstance(v, tuple) else v for k, v in self._shared().items()}
        return {"model": self.model, **shared, **self.encoder.to_dict()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PolicyConfig:
        """Inverse of :meth:`to_dict`; an unknown key is refused by name. A dict of the
        older flat form reads the same: its ``None`` options (those the model lacked) are
        dropped, an option it lacks is taken at the model's default."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"PolicyConfig.from_dict: got {type(data).__name__}, expected a dict")
        data = dict(data)
        model = data.pop("model", "dipole")
        if not isinstance(model, str):
            raise ConfigError(f"model: got {model!r}, expected a model name")
        own = set(model_class(model).field_names())
        lacked = {k for k, v in data.items() if v is None and k in LEGACY_MODEL_FIELDS} - own
        options = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls.for_model(model, **{k: v for k, v in options.items() if k not in lacked})

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_json(cls, text: str) -> PolicyConfig:
        return cls.from_dict(json.loads(text))

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        encoder_cls = model_class(self.model)
        if type(self.encoder) is not encoder_cls:
            raise ConfigError(
                f"encoder: got a {type(self.encoder).__name__}, but the {self.model!r} model's "
                f"is a {encoder_cls.__name__} (build the config with PolicyConfig.for_model)"
            )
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
                object.__setattr__(self, name, tuple(value))
        self._check_values()

    def _check_values(self) -> None:
        def need(ok: bool, name: str, expected: str) -> None:
            if not ok:
                value = getattr(self, name, None)
                value = getattr(self.encoder, name) if value is None else value
                raise ConfigError(f"{name}: got {value!r}, expected {expected}")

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
        crop = getattr(self.encoder, "crop_size", 0)
        need(
            crop <= self.image_size,
            "crop_size",
            f"0 (no crop) or an integer in [1, image_size={self.image_size}]",
        )
        if self.uses_rgb and self.encoder.image_encoder == "resnet18":
            # the ResNet-18's five stride-2 stages need 32 px
            if crop:
                need(
                    crop >= 32,
                    "crop_size",
                    f"0 (no crop) or >= 32 (the {self.model!r} model's ResNet-18 needs 32 x 32 px)",
                )
            else:
                need(
                    self.image_size >= 32,
                    "image_size",
                    f">= 32 (the {self.model!r} model's ResNet-18 needs 32 x 32 px)",
                )
        need(
            isinstance(self.proprio_noise, (int, float))
            and not isinstance(self.proprio_noise, bool)
            and 0.0 <= float(self.proprio_noise) < float("inf"),
            "proprio_noise",
            "a finite number >= 0 (0: no noise)",
        )
        need(self.sampler in get_args(SamplerName), "sampler", f"one of {get_args(SamplerName)}")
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


_SHARED = frozenset(f.name for f in fields(PolicyConfig)) - {"model", "encoder"}


def _split(encoder_cls: type[EncoderConfig], options: Mapping[str, Any]) -> tuple[dict, dict]:
    """``options`` as ``(shared, the model's own)``; an option of neither is refused by name."""
    own_names = set(encoder_cls.field_names())
    shared = {k: v for k, v in options.items() if k in _SHARED}
    own = {k: v for k, v in options.items() if k in own_names}
    for name, value in options.items():
        if name in LEGACY_MODEL_FIELDS and name not in own_names:
            raise ConfigError(
                f"{name}: got {value!r}, but the {encoder_cls.name!r} model has no such option "
                "(leave it unset)"
            )
    unknown = sorted(set(options) - set(shared) - set(own))
    if unknown:
        valid = sorted(_SHARED | own_names)
        raise ConfigError(f"unknown PolicyConfig fields {unknown}; valid fields: {valid}")
    return shared, own
