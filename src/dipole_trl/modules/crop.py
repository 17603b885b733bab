"""Diffusion Policy's image augmentation inside the policy: a random crop in training,
the centre crop at inference.

Diffusion Policy crops 84 x 84 out of its 96 x 96 frames (``CropRandomizer``, ratio
0.875): a random window per image while training, the centred window in eval mode.
The DIPOLE paper is silent on augmentation, so the paper preset does not crop
(``PolicyConfig.crop_size = 0``); ``crop_size`` switches it on for any model with an
image encoder. The crop lives in the policy, not in the data pipeline, so that a
checkpoint evaluates on full frames wherever it goes: the env, the demonstration buffer
and :mod:`dipole_trl.deploy` keep rendering at ``image_size``.

The RGB-D baselines' depth map is cropped with the RGB image's window (one window per
image, history steps included).
"""

from __future__ import annotations

import torch
from torch import nn

from dipole_trl.geometry import crop_at, crop_windows

__all__ = ["ImageCrop"]


class ImageCrop(nn.Module):
    """Crops ``[*B, C, H, W]`` images (and ``[*B, H, W]`` depth maps) to ``size x size``.

    Random windows in training mode (torch's global generator, so a seeded run and its
    resumption repeat them), the centred window in eval mode; each of the ``prod(*B)``
    images gets its own window, shared by its depth map.

    Args:
        size: side of the square crop, pixels.

    Examples:
        >>> import torch
        >>> crop = ImageCrop(56)
        >>> rgb = torch.zeros(4, 2, 3, 64, 64, dtype=torch.uint8)
        >>> depth = torch.ones(4, 2, 64, 64)
        >>> out_rgb, out_depth = crop(rgb, depth)
        >>> out_rgb.shape, out_depth.shape
        (torch.Size([4, 2, 3, 56, 56]), torch.Size([4, 2, 56, 56]))
        >>> crop.eval()(rgb)[0].shape                   # the centre crop, depth optional
        torch.Size([4, 2, 3, 56, 56])
    """

    def __init__(self, size: int) -> None:
        super().__init__()
        if not (isinstance(size, int) and size >= 1):
            raise ValueError(f"ImageCrop: size must be an integer >= 1, got {size!r}")
        self.size = size

    def forward(
        self, rgb: torch.Tensor, depth: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``[*B, C, H, W]``, optional ``[*B, H, W]`` -> ``[*B, C, s, s]``, ``[*B, s, s]``."""
        *lead, c, height, width = rgb.shape
        images = rgb.reshape(-1, c, height, width)
        crop = (self.size, self.size)
        top, left = crop_windows(
            images.shape[0], (height, width), crop, random=self.training, device=rgb.device
        )
        rgb = crop_at(images, top, left, crop).reshape(*lead, c, *crop)
        if depth is not None:
            if depth.shape[:-2] != tuple(lead) or depth.shape[-2:] != (height, width):
                raise ValueError(
                    f"ImageCrop: depth {tuple(depth.shape)} does not match the image "
                    f"{tuple(lead)} + (C, {height}, {width})"
                )
            depth = crop_at(depth.reshape(-1, 1, height, width), top, left, crop)
            depth = depth.reshape(*lead, *crop)
        return rgb, depth

    def extra_repr(self) -> str:
        return f"size={self.size}"
