"""Image transforms that keep the storage dtype: resize and Diffusion Policy's random crop.

Images stay uint8 ``[*B, 3, H, W]`` in storage and through these transforms (the
policy's encoder turns them into floats), so a replay buffer keeps a quarter of the
bytes of float32 frames. Depth maps ``[*B, H, W]`` are handled with ``channel_dim=False``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from dipole_trl.geometry import crop_at, crop_windows
from dipole_trl.keys import RGB_KEY

__all__ = ["ImageResize", "RandomCrop", "resize_intrinsics"]


def resize_intrinsics(
    intrinsics: torch.Tensor,
    in_hw: Sequence[int],
    out_hw: Sequence[int],
    *,
    sampling: Literal["area", "nearest"] = "area",
) -> torch.Tensor:
    """``K [*, 3, 3]`` of a frame resized from ``in_hw`` to ``out_hw``.

    With ``s = out / in`` per axis, ``f' = f * s`` and

    * ``sampling="area"`` (bilinear / area resizing, pixel centres aligned):
      ``c' = (c + 0.5) * s - 0.5``, so MuJoCo's centre ``(W - 1) / 2`` maps to ``(W' - 1) / 2``;
    * ``sampling="nearest"`` (torch's nearest: output pixel ``i`` reads input pixel
      ``floor(i / s)``): ``c' = c * s``, exact for integer factors ``1 / s`` (each depth
      value keeps the ray it was measured on), within one input pixel otherwise.

    Examples:
        >>> K = torch.tensor([[100.0, 0, 63.5], [0, 100.0, 63.5], [0, 0, 1]])
        >>> resize_intrinsics(K, (128, 128), (64, 64))[:2].tolist()
        [[50.0, 0.0, 31.5], [0.0, 50.0, 31.5]]
    """
    if sampling not in ("area", "nearest"):
        raise ValueError(f"sampling: got {sampling!r}, expected 'area' or 'nearest'")
    sy, sx = out_hw[0] / in_hw[0], out_hw[1] / in_hw[1]
    k = intrinsics.clone()
    k[..., 0, :] *= sx
    k[..., 1, :] *= sy
    if sampling == "area":
        k[..., 0, 2] += 0.5 * sx - 0.5
        k[..., 1, 2] += 0.5 * sy - 0.5
    return k


def _as_images(x: torch.Tensor, channel_dim: bool) -> tuple[torch.Tensor, torch.Size]:
    """``[*B, C, H, W]`` (or ``[*B, H, W]``) -> ``[n, C, H, W]`` and the leading shape."""
    lead = x.shape[:-3] if channel_dim else x.shape[:-2]
    c = x.shape[-3] if channel_dim else 1
    return x.reshape(-1, c, *x.shape[-2:]), lead


def _respec(spec, shape: torch.Size):
    if isinstance(spec, Bounded):
        low, high = spec.space.low.flatten()[0], spec.space.high.flatten()[0]
        return Bounded(low, high, shape=shape, dtype=spec.dtype, device=spec.device)
    return type(spec)(shape=shape, dtype=spec.dtype, device=spec.device)


class _ImageTransform(Transform):
    """Shared plumbing of the image transforms: the same step on reset, plain calls and
    replay-buffer samples, and the spec of an image resized to ``(height, width)``."""

    height: int
    width: int

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            spec = observation_spec[in_key]
            observation_spec[out_key] = _respec(
                spec, torch.Size((*spec.shape[:-2], self.height, self.width))
            )
        return observation_spec


class ImageResize(_ImageTransform):
    """Resizes images to the policy's resolution, keeping their dtype (uint8 stays uint8).

    Args:
        height, width: output size.

    Keyword Args:
        in_keys: image keys ``[*B, C, H, W]`` (``[*B, H, W]`` with ``channel_dim=False``).
        out_keys: where the resized images go (default: in place).
        interpolation: ``"bilinear"`` (antialiased when shrinking; the RGB default),
            ``"nearest"`` (depth: never mixes foreground and background) or ``"area"``.
        channel_dim: whether the images have a channel dimension.
        intrinsics_key: if given, that ``K [*B, 3, 3]`` is rescaled to match this
            transform's sampling (:func:`resize_intrinsics`): attach it to the depth
            resize (``"nearest"``, integer factors back-project exactly).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from dipole_trl.keys import RGB_KEY
        >>> td = TensorDict({RGB_KEY: torch.randint(0, 256, (4, 2, 3, 128, 128), dtype=torch.uint8)}, [4])
        >>> out = ImageResize(96, 96)(td)[RGB_KEY]
        >>> out.shape, out.dtype
        (torch.Size([4, 2, 3, 96, 96]), torch.uint8)
    """

    def __init__(
        self,
        height: int,
        width: int,
        *,
        in_keys: Sequence[NestedKey] = (RGB_KEY,),
        out_keys: Sequence[NestedKey] | None = None,
        interpolation: Literal["bilinear", "nearest", "area"] = "bilinear",
        channel_dim: bool = True,
        intrinsics_key: NestedKey | None = None,
    ) -> None:
        super().__init__(
            in_keys=list(in_keys), out_keys=list(in_keys if out_keys is None else out_keys)
        )
        if len(self.out_keys) != len(self.in_keys):
            raise ValueError(
                f"out_keys: got {self.out_keys}, expected one per in_key {self.in_keys}"
            )
        if interpolation not in ("bilinear", "nearest", "area"):
            raise ValueError(
                f"interpolation: got {interpolation!r}, expected 'bilinear', 'nearest' or 'area'"
            )
        self.height, self.width = int(height), int(width)
        self.interpolation = interpolation
        self.channel_dim = channel_dim
        self.intrinsics_key = intrinsics_key

    def _apply_transform(self, image: torch.Tensor) -> torch.Tensor:
        if image.shape[-2:] == (self.height, self.width):
            return image
        x, lead = _as_images(image, self.channel_dim)
        dtype = image.dtype
        y = x.float()
        if self.interpolation == "bilinear":
            y = F.interpolate(
                y,
                size=(self.height, self.width),
                mode="bilinear",
                align_corners=False,
                antialias=True,
            )
        else:
            y = F.interpolate(y, size=(self.height, self.width), mode=self.interpolation)
        if not dtype.is_floating_point:
            info = torch.iinfo(dtype)
            y = y.round_().clamp_(info.min, info.max)
        y = y.to(dtype)
        return y.reshape(*lead, *y.shape[1 if self.channel_dim else 2 :])

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        in_hw = None
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            value = next_tensordict.get(in_key, default=None)
            if value is None:
                continue
            in_hw = value.shape[-2:]
            next_tensordict.set(out_key, self._apply_transform(value))
        if self.intrinsics_key is not None and in_hw is not None:
            k = next_tensordict.get(self.intrinsics_key)
            sampling = "nearest" if self.interpolation == "nearest" else "area"
            next_tensordict.set(
                self.intrinsics_key,
                resize_intrinsics(k, in_hw, (self.height, self.width), sampling=sampling),
            )
        return next_tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(height={self.height}, width={self.width}, "
            f"interpolation={self.interpolation!r}, in_keys={self.in_keys})"
        )


class RandomCrop(_ImageTransform):
    """Diffusion Policy's crop: random in training, centred in eval (``.eval()``).

    Every image of the batch, history steps included, gets its own offset (as in
    Diffusion Policy's ``CropRandomizer``, which folds ``[B, To]`` into one batch).
    The dtype is kept. Typical use: ``RandomCrop(84, 84)`` on 96 x 96 frames, as a
    replay-buffer transform for training and, in eval mode, in front of the policy.

    Args:
        height, width: crop size.

    Keyword Args:
        in_keys, out_keys: image keys ``[*B, C, H, W]`` (``[*B, H, W]`` with
            ``channel_dim=False``); out defaults to in place.
        channel_dim: whether the images have a channel dimension.
        seed: seeds the transform's own generator; ``None`` uses torch's global one.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from dipole_trl.keys import RGB_KEY
        >>> td = TensorDict({RGB_KEY: torch.zeros(8, 2, 3, 96, 96, dtype=torch.uint8)}, [8])
        >>> crop = RandomCrop(84, 84, seed=0)
        >>> crop(td.clone())[RGB_KEY].shape
        torch.Size([8, 2, 3, 84, 84])
        >>> _ = crop.eval()                                  # centre crop from now on
    """

    def __init__(
        self,
        height: int,
        width: int,
        *,
        in_keys: Sequence[NestedKey] = (RGB_KEY,),
        out_keys: Sequence[NestedKey] | None = None,
        channel_dim: bool = True,
        seed: int | None = None,
    ) -> None:
        super().__init__(
            in_keys=list(in_keys), out_keys=list(in_keys if out_keys is None else out_keys)
        )
        if len(self.out_keys) != len(self.in_keys):
            raise ValueError(
                f"out_keys: got {self.out_keys}, expected one per in_key {self.in_keys}"
            )
        self.height, self.width = int(height), int(width)
        self.channel_dim = channel_dim
        self.seed = seed
        self._generator: torch.Generator | None = None

    def __getstate__(self):
        state = super().__getstate__()
        state["_generator"] = None
        return state

    def _get_generator(self) -> torch.Generator | None:
        if self.seed is None:
            return None
        if self._generator is None:
            self._generator = torch.Generator().manual_seed(self.seed)
        return self._generator

    def _apply_transform(self, image: torch.Tensor) -> torch.Tensor:
        h, w = image.shape[-2:]
        if h < self.height or w < self.width:
            raise ValueError(
                f"RandomCrop: got images of {h} x {w}, expected at least {self.height} x {self.width}"
            )
        x, lead = _as_images(image, self.channel_dim)
        crop = (self.height, self.width)
        top, left = crop_windows(
            x.shape[0],
            (h, w),
            crop,
            random=self.training,
            generator=self._get_generator(),
            device=x.device,
        )
        out = crop_at(x, top, left, crop)
        return out.reshape(*lead, *out.shape[1 if self.channel_dim else 2 :])

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            value = next_tensordict.get(in_key, default=None)
            if value is not None:
                next_tensordict.set(out_key, self._apply_transform(value))
        return next_tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(height={self.height}, width={self.width}, "
            f"training={self.training}, in_keys={self.in_keys})"
        )
