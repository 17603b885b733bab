"""The DIPOLE policy and its baselines as TensorDict modules.

:func:`make_policy` builds a :class:`DiffusionPolicy`: encoders, modality dropout and
fusion (:class:`~dipole_trl.modules.condition.ObservationEncoder`), a conditional 1D
U-Net and a DDPM noise schedule, with the normalization of actions, proprioception and
point clouds kept in buffers. Keys are bound here, at the edge; every network below
takes tensors.

Timing (Diffusion Policy's convention; the paper's ``n_obs_steps=3, horizon=8,
n_action_steps=4``)::

    env step       t-2   t-1    t    t+1   t+2   t+3   t+4   t+5
    observed        o     o     o                                  n_obs_steps  = 3 (To)
    predicted       a     a     a     a     a     a     a     a    horizon      = 8 (T)
    executed                    a     a     a     a                n_action_steps = 4 (Ta)
                                ^ index n_obs_steps - 1 of the predicted chunk

The policy observes the ``To`` latest frames, denoises a chunk of ``T`` actions that
starts at the oldest observed step, and executes the ``Ta`` actions from the current
step on (``"action_chunk"``); the evaluation's lockstep loop (or, with
``evaluate(..., loop="collector")``, :class:`torchrl.modules.MultiStepActorWrapper`) feeds
them to the environment one per step and calls the policy again when they run out.

Kept whole: :class:`DiffusionPolicy` is one object (its keys, normalization, input checks,
masking, training forward and sampling share its state), and :func:`make_policy` is the
few lines that assemble it; apart they would each read the other's internals.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any, Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase, interaction_type
from tensordict.utils import NestedKey

from dipole_trl.configs.policy import ModelName, PolicyConfig
from dipole_trl.keys import ACTION_KEY, validate_entry
from dipole_trl.modules import build_encoder
from dipole_trl.modules.condition import MaskedModality, ObservationEncoder
from dipole_trl.modules.crop import ImageCrop
from dipole_trl.modules.diffusion import NoiseScheduler, SamplerName
from dipole_trl.modules.normalizer import MinMaxNormalizer
from dipole_trl.modules.unet1d import ConditionalUnet1D

__all__ = ["DiffusionPolicy", "make_policy", "count_parameters"]

CompileMode = Literal["default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs"]


class DiffusionPolicy(TensorDictModuleBase):
    """A diffusion policy over an action chunk, conditioned on encoded observations.

    Reads the observation history (``[*B, To, ...]`` entries of :mod:`dipole_trl.keys`)
    and writes the de-normalized predicted chunk ``action_pred [*B, T, Da]`` and the
    actions to execute ``action_chunk [*B, Ta, Da]`` (``policy.select_out_keys(...)``
    keeps either). By default (and under TorchRL's ``RANDOM`` interaction type, which
    collectors set) every call draws a real sample from Gaussian noise, as the paper
    samples; under ``set_interaction_type(InteractionType.DETERMINISTIC)`` the noise
    comes from a generator seeded with :attr:`deterministic_seed` at every call, so the
    same observations give the same actions (TorchRL's evaluation convention). Use
    :func:`make_policy` (a model name) or :meth:`from_config` to build one; its
    :class:`~dipole_trl.configs.policy.PolicyConfig` is ``policy.config``.

    The public methods below are what :class:`~dipole_trl.objectives.DiffusionLoss`,
    the evaluation and user code call: :meth:`encode`, :meth:`predict_noise`,
    :meth:`sample`, :meth:`normalize_action` / :meth:`unnormalize_action`,
    :meth:`set_normalization`, :meth:`masked` and :meth:`set_sampler`.

    Args:
        obs_encoder: observations -> global condition: an
            :class:`~dipole_trl.modules.condition.ObservationEncoder`, or any
            ``TensorDictModuleBase`` that declares its per-step feature size as an int
            attribute ``step_dim``. Such a module reads normalized observations at the
            config's keys (rgb float ``[*B, To, 3, H, W]`` in ``[-1, 1]``, points
            ``[*B, To, N, 3]`` normalized, point colours in ``[-1, 1]``, depth in metres,
            proprio ``[*B, To, Dp]`` normalized) and writes its first ``out_key``
            ``[*B, To, step_dim]``; it cannot be :meth:`masked`.
        unet: the noise predictor.
        scheduler: the noise schedule.
        config: the policy's config; its window, observation layout, sampler and keys
            are read from it (and nowhere else).
    """

    #: Seed of the initial (and DDPM) noise under ``InteractionType.DETERMINISTIC``.
    deterministic_seed: int = 0

    def __init__(
        self,
        obs_encoder: ObservationEncoder | TensorDictModuleBase,
        unet: ConditionalUnet1D,
        scheduler: NoiseScheduler,
        config: PolicyConfig,
    ) -> None:
        super().__init__()
        if config.horizon % unet.horizon_multiple:
            raise ValueError(
                f"horizon={config.horizon} must be divisible by {unet.horizon_multiple} "
                f"(the U-Net halves it {len(unet.down_modules) - 1} times)"
            )
        self.obs_encoder = obs_encoder
        self.unet = unet
        self.scheduler = scheduler
        self.config = config
        self.action_normalizer = MinMaxNormalizer(config.action_dim)
        self.proprio_normalizer = MinMaxNormalizer(config.proprio_dim)
        self.point_normalizer = MinMaxNormalizer(3)
        # Diffusion Policy's crop (random in train mode, centred in eval), before the encoder
        crop = getattr(config.encoder, "crop_size", 0)  # models with an image have one
        self.image_crop = ImageCrop(crop) if crop else None
        self.in_keys = list(config.observation_keys)
        self.out_keys = [config.action_pred_key, config.action_chunk_key]
        if isinstance(obs_encoder, ObservationEncoder):
            uses = (obs_encoder.uses_rgb, obs_encoder.uses_points)
            if uses != (config.uses_rgb, config.uses_points):
                raise ValueError(
                    f"the encoders (rgb {uses[0]}, points {uses[1]}) are not those of the "
                    f"{config.model!r} config"
                )
        elif isinstance(obs_encoder, TensorDictModuleBase):
            step_dim = getattr(obs_encoder, "step_dim", None)
            if not isinstance(step_dim, int) or isinstance(step_dim, bool) or step_dim < 1:
                raise TypeError(
                    f"obs_encoder: a {type(obs_encoder).__name__} must declare its per-step "
                    f"feature size as an int attribute step_dim >= 1; got {step_dim!r}"
                )
            unknown = [k for k in obs_encoder.in_keys if k not in self.in_keys]
            if unknown:
                raise KeyError(
                    f"obs_encoder reads {unknown}, which the {config.model!r} config does not "
                    f"observe; it observes {self.in_keys}"
                )
        else:
            raise TypeError(
                f"obs_encoder: got {type(obs_encoder).__name__}, expected an ObservationEncoder "
                "or a TensorDictModuleBase with a step_dim attribute"
            )

    @classmethod
    def from_config(cls, config: PolicyConfig) -> DiffusionPolicy:
        """Builds the encoders, fusion, U-Net and schedule that ``config`` describes."""
        return _build(config)

    # ---------------------------------------------------------- config views
    # Read-only views of the config (the one place these values live).
    action_dim = property(lambda self: self.config.action_dim)
    proprio_dim = property(lambda self: self.config.proprio_dim)
    n_obs_steps = property(lambda self: self.config.n_obs_steps)
    horizon = property(lambda self: self.config.horizon)
    n_action_steps = property(lambda self: self.config.n_action_steps)
    image_size = property(lambda self: self.config.image_size)
    num_points = property(lambda self: self.config.num_points)
    sampler = property(lambda self: self.config.sampler)
    num_inference_steps = property(lambda self: self.config.num_inference_steps)
    uses_point_color = property(lambda self: self.config.uses_point_color)
    rgb_key = property(lambda self: self.config.rgb_key)
    point_cloud_key = property(lambda self: self.config.point_cloud_key)
    point_color_key = property(lambda self: self.config.point_color_key)
    proprio_key = property(lambda self: self.config.proprio_key)
    depth_key = property(lambda self: self.config.depth_key)

    def set_sampler(
        self, sampler: SamplerName | None = None, num_inference_steps: int | None = None
    ) -> DiffusionPolicy:
        """Changes the inference sampler / steps after training (the weights do not depend on it)."""
        self.config = self.config.with_sampler(sampler, num_inference_steps)
        return self

    @contextlib.contextmanager
    def masked(self, modality: MaskedModality) -> Iterator[DiffusionPolicy]:
        """Zeroes the ``"rgb"`` or ``"point_cloud"`` feature (or ``"both"``) inside the block.

        The paper's masking evaluation: the encoder still runs, its feature is replaced by
        zeros before fusion. ``"none"`` changes nothing. The previous state is restored on
        exit, also on error.

        Raises:
            ValueError: an unknown modality, or one the model does not have.

        Examples:
            >>> from dipole_trl import make_policy
            >>> policy = make_policy("dipole", action_dim=2, proprio_dim=2, image_size=32,
            ...                      num_points=16, down_dims=(16, 32), horizon=8)
            >>> with policy.masked("rgb"):
            ...     policy.masked_modality
            'rgb'
            >>> policy.masked_modality
            'none'
        """
        if not isinstance(self.obs_encoder, ObservationEncoder):
            if modality == "none":
                yield self
                return
            raise ValueError(
                f"masked: got {modality!r}, but the obs_encoder "
                f"({type(self.obs_encoder).__name__}) has no masking; only ObservationEncoder masks"
            )
        allowed = ["none"]
        if self.obs_encoder.uses_rgb:
            allowed.append("rgb")
        if self.obs_encoder.uses_points:
            allowed.append("point_cloud")
        if len(allowed) == 3:
            allowed.append("both")
        if modality not in allowed:
            raise ValueError(
                f"masked: got {modality!r}, the {self.config.model!r} model can mask {allowed}"
            )
        previous = self.obs_encoder.masked_modality
        self.obs_encoder.masked_modality = modality
        try:
            yield self
        finally:
            self.obs_encoder.masked_modality = previous

    @property
    def masked_modality(self) -> MaskedModality:
        """The modality masked now (``"none"`` outside a :meth:`masked` block)."""
        return getattr(self.obs_encoder, "masked_modality", "none")

    # ------------------------------------------------------------ normalization
    def set_normalization(self, stats: Mapping[NestedKey, Mapping[str, torch.Tensor]]) -> None:
        """Sets the min/max normalizers from data statistics.

        Args:
            stats: ``{key: {"min": Tensor[D], "max": Tensor[D]}}`` with at least
                ``"action"`` and the proprioception key; the point-cloud key (per-axis
                ``[3]`` ranges) is optional and leaves points in metres when absent.
                ``dipole_trl.data`` computes this from a demonstration buffer.
        """
        for key, normalizer, required in (
            (ACTION_KEY, self.action_normalizer, True),
            (self.proprio_key, self.proprio_normalizer, True),
            (self.point_cloud_key, self.point_normalizer, False),
        ):
            entry = _lookup(stats, key)
            if entry is None:
                if required:
                    raise KeyError(
                        f"set_normalization: missing statistics for key {key!r}; got {list(stats)}"
                    )
                continue
            if "min" not in entry or "max" not in entry:
                raise KeyError(
                    f"set_normalization: key {key!r} needs 'min' and 'max', got {list(entry)}"
                )
            normalizer.set_stats(entry["min"], entry["max"])

    def normalize_action(self, action: torch.Tensor) -> torch.Tensor:
        """Actions in data units ``[..., Da]`` -> ``[-1, 1]``."""
        return self.action_normalizer.normalize(action)

    def unnormalize_action(self, action: torch.Tensor) -> torch.Tensor:
        """Normalized actions ``[..., Da]`` -> data units."""
        return self.action_normalizer.unnormalize(action)

    # --------------------------------------------------------------- networks
    @property
    def global_cond_dim(self) -> int:
        return self.n_obs_steps * self.obs_encoder.step_dim

    @property
    def _reads(self) -> tuple[bool, bool, bool]:
        """``(rgb, depth, points)``: what the config feeds the encoder (checked in ``__init__``)."""
        return self.config.uses_rgb, self.config.uses_depth, self.config.uses_points

    def validate(self, tensordict: TensorDictBase) -> None:
        """Raises a ``KeyError`` / ``ValueError`` / ``TypeError`` naming the bad entry."""
        # The image side is checked (a conv net trained at one resolution runs silently
        # at another); the number of points is not: PointNet pools over any number.
        to, s = self.n_obs_steps, self.image_size
        uses_rgb, uses_depth, uses_points = self._reads
        if uses_rgb:
            channels = 3 if uses_depth else getattr(self.config.encoder, "rgb_in_channels", 3)
            validate_entry(
                tensordict,
                self.rgb_key,
                dtype=torch.uint8,
                trailing=(to, channels, s, s),
                layout=f"[*B, To={to}, {channels}, H={s}, W={s}]",
            )
        if uses_depth:
            validate_entry(
                tensordict,
                self.depth_key,
                trailing=(to, s, s),
                layout=f"[*B, To={to}, H={s}, W={s}]",
            )
        if uses_points:
            validate_entry(
                tensordict,
                self.point_cloud_key,
                trailing=(to, None, 3),
                layout=f"[*B, To={to}, N, 3]",
            )
            if self.uses_point_color:
                validate_entry(
                    tensordict,
                    self.point_color_key,
                    trailing=(to, tensordict.get(self.point_cloud_key).shape[-2], 3),
                    layout=f"[*B, To={to}, N (as the point cloud), 3]",
                )
        validate_entry(
            tensordict,
            self.proprio_key,
            trailing=(to, self.proprio_dim),
            layout=f"[*B, To={to}, Dp={self.proprio_dim}]",
        )

    def encode(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Validates and normalizes the observations and returns the global condition.

        Returns:
            ``[*B, G]`` with ``G = n_obs_steps * per-step condition size``.
        """
        self.validate(tensordict)
        uses_rgb, uses_depth, uses_points = self._reads
        rgb = points = depth = color = None
        if uses_rgb:
            rgb = tensordict.get(self.rgb_key)
        if uses_depth:
            depth = tensordict.get(self.depth_key)  # metres; the encoder normalizes it
        if self.image_crop is not None:
            rgb, depth = self.image_crop(rgb, depth)  # uint8 frames and metres, one window
        if rgb is not None:
            # uint8 [0, 255] -> [-1, 1], Diffusion Policy's image normalization.
            rgb = rgb.to(torch.float32) * (2.0 / 255.0) - 1.0
        if uses_points:
            points = tensordict.get(self.point_cloud_key).to(torch.float32)
            point_encoder = getattr(self.obs_encoder, "point_encoder", None)
            if not getattr(point_encoder, "metric_input", False):
                points = self.point_normalizer.normalize(points)  # a voxel grid needs metres
            if self.uses_point_color:
                color = tensordict.get(self.point_color_key).to(torch.float32) * 2.0 - 1.0
        proprio = self.proprio_normalizer.normalize(
            tensordict.get(self.proprio_key).to(torch.float32)
        )
        if self.training and self.config.proprio_noise > 0:
            # train-time only: the hand's position no longer tells which demonstration
            # (hence which target) a window comes from (docs/policy.md)
            proprio = proprio + self.config.proprio_noise * torch.randn_like(proprio)
        if not isinstance(self.obs_encoder, ObservationEncoder):
            return self._encode_module(tensordict, proprio, rgb, points, color, depth)
        if color is not None:
            points = torch.cat([points, color], dim=-1)
        return self.obs_encoder(proprio, rgb=rgb, points=points, depth=depth)

    def _encode_module(self, tensordict, proprio, rgb, points, color, depth) -> torch.Tensor:
        """A TensorDict ``obs_encoder`` on the normalized observations: ``[*B, To * step_dim]``."""
        entries = {self.proprio_key: proprio}
        for key, value in (
            (self.rgb_key, rgb),
            (self.point_cloud_key, points),
            (self.point_color_key, color),
            (self.depth_key, depth),
        ):
            if value is not None:
                entries[key] = value
        td = TensorDict(entries, batch_size=tensordict.batch_size, device=tensordict.device)
        key = self.obs_encoder.out_keys[0]
        feature = self.obs_encoder(td).get(key)
        expected = (*tensordict.batch_size, self.n_obs_steps, self.obs_encoder.step_dim)
        if tuple(feature.shape) != expected:
            raise ValueError(
                f"obs_encoder wrote {key!r} with shape {list(feature.shape)}, expected "
                f"[*B, To, step_dim] = {list(expected)}"
            )
        return feature.flatten(-2)

    def predict_noise(
        self, noisy_action: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor
    ) -> torch.Tensor:
        """``eps_theta(a_t, t | c)``: ``[B, T, Da]``, int ``[B]`` (or scalar), ``[B, G]`` -> ``[B, T, Da]``."""
        return self.unet(noisy_action, timestep, global_cond)

    def compile_sampler(
        self, enabled: bool = True, *, mode: CompileMode = "default", **kwargs: Any
    ) -> DiffusionPolicy:
        """Samples through one ``torch.compile`` d denoising step (eager again with ``False``).

        The compiled step is the U-Net and the reverse update of
        :meth:`~dipole_trl.modules.diffusion.NoiseScheduler.step_table` on tensors of
        fixed shapes: the diffusion step and its coefficients are tensor inputs, the
        condition's share of FiLM (:meth:`ConditionalUnet1D.condition_cache`) is computed
        once per chunk outside it, and the noise is drawn outside it, in the order the
        eager sampler draws it, so that both give the same chunk for the same seed (to
        float rounding). One graph serves every step and both samplers; a new batch size
        compiles once more. ``mode="reduce-overhead"`` replays the step as a CUDA graph.
        A runtime choice, not saved with the weights; compile after making copies of the
        policy (an EMA), not before.

        Keyword Args:
            mode: ``torch.compile``'s mode.
            **kwargs: more arguments of ``torch.compile`` (``backend``, ...).

        Examples:
            >>> from dipole_trl import make_policy
            >>> policy = make_policy("dipole", action_dim=2, proprio_dim=2, image_size=32,
            ...                      num_points=16, down_dims=(16, 32), horizon=8)
            >>> policy.compile_sampler().sampler_compiled
            True
            >>> policy.compile_sampler(False).sampler_compiled
            False
        """
        step = None
        if enabled:
            step = torch.compile(
                self._denoise_step, fullgraph=True, dynamic=False, mode=mode, **kwargs
            )
        self.__dict__["_compiled_step"] = step
        return self

    @property
    def sampler_compiled(self) -> bool:
        """Whether :meth:`sample` runs the compiled step (:meth:`compile_sampler`)."""
        return self.__dict__.get("_compiled_step") is not None

    def _denoise_step(
        self,
        sample: torch.Tensor,
        timestep: torch.Tensor,
        coef: torch.Tensor,
        noise: torch.Tensor,
        cond_cache: list[torch.Tensor],
    ) -> torch.Tensor:
        """``x_t -> x_prev``: the U-Net and one reverse update; tensors only (compiled)."""
        eps = self.unet(sample, timestep, cond_cache=cond_cache)
        return self.scheduler.table_step(eps, sample, noise, coef)

    @torch.no_grad()
    def sample(
        self,
        global_cond: torch.Tensor,
        *,
        sampler: SamplerName | None = None,
        num_inference_steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Denoises a chunk from Gaussian noise: ``[B, G]`` -> normalized ``[B, T, Da]``.

        Eager and compiled (:meth:`compile_sampler`) run the same loop: the visited steps
        as a device tensor and the update coefficients
        (:meth:`~dipole_trl.modules.diffusion.NoiseScheduler.step_table`) are built once per
        sampler, step count, device and dtype and kept, so the loop constructs no tensor
        but the DDPM noise it draws, copies nothing from the host and never waits for the
        device (no ``.item()``, no branch on a tensor).
        """
        sampler = sampler or self.sampler
        num_inference_steps = num_inference_steps or self.num_inference_steps
        cache = self.unet.condition_cache(global_cond)  # the same at every denoising step
        shape = (global_cond.shape[0], self.horizon, self.action_dim)
        device, dtype = global_cond.device, global_cond.dtype
        steps, timesteps, table = self._step_table(sampler, num_inference_steps, device)
        compiled = self.__dict__.get("_compiled_step")
        step = compiled or self._denoise_step
        x = torch.randn(shape, generator=generator, device=device, dtype=dtype)
        no_noise = torch.zeros_like(x)
        for i, t in enumerate(steps):
            # drawn where DDPM draws (every step but t = 0), in the stream's order
            draw = sampler == "ddpm" and t > 0
            noise = (
                torch.randn(shape, generator=generator, device=device, dtype=dtype)
                if draw
                else no_noise
            )
            if compiled is None:
                x = step(x, timesteps[i], table[i], noise, cache)
            else:
                torch.compiler.cudagraph_mark_step_begin()  # the previous output may be reused
                x = step(x, timesteps[i], table[i], noise, cache).clone()
        return x

    def _step_table(
        self, sampler: SamplerName, num_inference_steps: int, device: torch.device
    ) -> tuple[list[int], torch.Tensor, torch.Tensor]:
        """``(steps, timesteps [S] int64, table [S, 6])`` on ``device``, built once and kept."""
        tables = self.__dict__.setdefault("_step_tables", {})
        key = (sampler, num_inference_steps, device)
        if key not in tables:
            steps, table = self.scheduler.step_table(sampler, num_inference_steps)
            timesteps = torch.tensor(steps, dtype=torch.long, device=device)
            tables[key] = (steps, timesteps, table.to(device))
        return tables[key]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        cond = self.encode(tensordict).reshape(-1, self.global_cond_dim)
        generator = None
        if interaction_type() is InteractionType.DETERMINISTIC:
            # TorchRL's evaluation convention: the same observations, the same actions
            generator = torch.Generator(device=cond.device).manual_seed(self.deterministic_seed)
        action = self.unnormalize_action(self.sample(cond, generator=generator)).reshape(
            *batch, self.horizon, self.action_dim
        )
        start = self.n_obs_steps - 1
        # by name, not by position in out_keys: select_out_keys may have dropped either
        # (its hook filters what the caller sees)
        tensordict.set(self.config.action_pred_key, action)
        tensordict.set(
            self.config.action_chunk_key, action[..., start : start + self.n_action_steps, :]
        )
        return tensordict


def _lookup(stats: Mapping, key: NestedKey):
    if isinstance(stats, TensorDictBase):
        return stats.get(key, None)
    for k, v in stats.items():
        if k == key or (isinstance(k, (tuple, list)) and tuple(k) == key):
            return v
    return None


def make_policy(
    name: ModelName = "dipole", *, action_dim: int, proprio_dim: int, **overrides: Any
) -> DiffusionPolicy:
    """Builds DIPOLE, one of its ablations, or a single-modality baseline.

    ========================  =========================================================
    ``dipole``                RGB ResNet-18 + point-cloud PointNet, modality dropout 0.2,
                              shared-latent cross-attention with residual (the paper)
    ``dipole_no_dropout``     the same without modality dropout (Table 2)
    ``dipole_no_residual``    the same without the residual around cross-attention
    ``dipole_concat``         dropout, then the two features concatenated (no attention)
    ``dipole_early_fusion``   one PointNet over coloured points ``[x, y, z, r, g, b]``:
                              RGB joins the geometry at the encoder's input
    ``rgb_resnet18``          Diffusion Policy with the GroupNorm ResNet-18 (RGB only)
    ``pc_dp3``                DP3's PointNet (64-d, point cloud only)
    ``rgbd_resnet18``         the GroupNorm ResNet-18 on RGB + metric depth (4 channels)
    ``rgbd_vit``              a timm ViT from scratch on RGB-D, CLS feature
    ``rgbd_multimae``         MultiMAE (rgb / depth patch adapters, one shared ViT);
                              from scratch unless ``dipole_trl.pretrain.multimae``
                              weights are loaded (``load_pretrained_encoder``)
    ``pc_ponderv2``           PonderV2's SpUNet over 5 mm voxels (extra ``ponderv2``);
                              from scratch unless ``dipole_trl.pretrain.ponderv2``
                              weights are loaded
    ========================  =========================================================

    Each name is one class of the model registry (:mod:`dipole_trl.configs.encoders`),
    which holds its options and says what it is made of; the builder registered for that
    class (:mod:`dipole_trl.modules.builders`, the last four in
    :mod:`dipole_trl.modules.baselines`) builds its observation encoder. A new model is
    one :func:`~dipole_trl.configs.encoders.register_model` class and one
    :func:`~dipole_trl.modules.builders.encoder_builder` function.

    Every variant shares the proprio MLP and the diffusion head. The per-step condition
    is ``fusion (256) + proprio (64) = 320`` for DIPOLE, so the paper's global condition
    is ``3 x 320 = 960`` and its U-Net has 76,756,105 parameters.

    Args:
        name: one of the names above.

    Keyword Args:
        action_dim: ``Da`` (paper: 9).
        proprio_dim: ``Dp``.
        **overrides: fields of :class:`~dipole_trl.configs.policy.PolicyConfig` and of the
            model's class (their defaults are the paper's Table S1); one the model pins or
            does not have is refused by name.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from dipole_trl import make_policy, keys
        >>> policy = make_policy("dipole", action_dim=9, proprio_dim=9, image_size=32,
        ...                      num_points=64, down_dims=(32, 64, 128), num_inference_steps=4)
        >>> obs = TensorDict({
        ...     keys.RGB_KEY: torch.randint(0, 256, (2, 3, 3, 32, 32), dtype=torch.uint8),
        ...     keys.POINT_CLOUD_KEY: torch.randn(2, 3, 64, 3),
        ...     keys.PROPRIO_KEY: torch.randn(2, 3, 9)}, batch_size=[2])
        >>> out = policy.eval()(obs)
        >>> out[keys.ACTION_PRED_KEY].shape, out[keys.ACTION_CHUNK_KEY].shape
        (torch.Size([2, 8, 9]), torch.Size([2, 4, 9]))
        >>> policy.config.encoder.dropout_p, policy.config.window
        (0.2, DataWindow(n_obs_steps=3, horizon=8, n_action_steps=4))
    """
    config = PolicyConfig.for_model(
        name, action_dim=action_dim, proprio_dim=proprio_dim, **overrides
    )
    return DiffusionPolicy.from_config(config)


def _build(cfg: PolicyConfig) -> DiffusionPolicy:
    """The builder of the model's class builds the observation encoder; the head is shared."""
    return _assemble(cfg, build_encoder(cfg))


def _assemble(cfg: PolicyConfig, obs_encoder: ObservationEncoder) -> DiffusionPolicy:
    """The diffusion head every variant shares, around its observation encoder."""
    unet = ConditionalUnet1D(
        cfg.action_dim,
        cfg.n_obs_steps * obs_encoder.step_dim,
        diffusion_step_embed_dim=cfg.diffusion_step_embed_dim,
        down_dims=tuple(cfg.down_dims),
        kernel_size=cfg.kernel_size,
        n_groups=cfg.n_groups,
    )
    return DiffusionPolicy(obs_encoder, unet, NoiseScheduler(cfg.num_train_timesteps), cfg)


def count_parameters(module: torch.nn.Module) -> int:
    """Number of parameters of ``module``."""
    return sum(p.numel() for p in module.parameters())
