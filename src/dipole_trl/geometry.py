"""Pixel and camera geometry shared by the networks and the transforms: tensors in, tensors out.

Two families, each written once and used on both sides of the package:

* **Back-projection** (:func:`back_project`): every pixel of a depth frame as a
  world-frame point through the pinhole intrinsics ``K`` and the camera-to-world
  extrinsics. :class:`~dipole_trl.transforms.DepthToPointCloud` builds the point cloud
  from it; PonderV2's renderer (:mod:`dipole_trl.modules.ponder`) casts its rays with it.
* **Crop windows** (:func:`crop_windows`, :func:`crop_at`): the top-left corners of ``n``
  random or centred windows and their gather. The policy's
  :class:`~dipole_trl.modules.crop.ImageCrop` and the transform
  :class:`~dipole_trl.transforms.RandomCrop` crop with them.

Camera conventions (``convention=``), with pixel ``(u, v)`` = (column, row) and depth
``d`` in metres along the optical axis::

    "opengl" (MuJoCo's cameras; the default)   x = (u - cx) d / fx   y = -(v - cy) d / fy   z = -d
    "opencv"                                   x = (u - cx) d / fx   y =  (v - cy) d / fy   z =  d

    world = extrinsics @ [x, y, z, 1]

For MuJoCo, ``fx = fy = (H / 2) / tan(fovy / 2)``, ``cx = (W - 1) / 2``,
``cy = (H - 1) / 2`` and the extrinsics are ``[[cam_xmat, cam_xpos], [0, 0, 0, 1]]``.

This module imports nothing of dipole_trl: it is the ground floor that
:mod:`dipole_trl.modules` and :mod:`dipole_trl.transforms` both stand on.
"""

from __future__ import annotations

from typing import Literal

import torch

__all__ = ["CameraConvention", "back_project", "check_camera", "crop_at", "crop_windows"]

CameraConvention = Literal["opengl", "opencv"]


def check_camera(depth: torch.Tensor, intrinsics: torch.Tensor, extrinsics: torch.Tensor) -> None:
    """Refuses intrinsics ``[*, 3, 3]`` / extrinsics ``[*, 4, 4]`` whose batch is not that of
    ``depth [*, H, W]``, naming the tensor, its shape and the one expected.

    Raises:
        ValueError: a shape that does not fit.
    """
    if depth.ndim < 2:
        raise ValueError(f"depth: got shape {list(depth.shape)}, expected [*, H, W]")
    batch = depth.shape[:-2]
    if intrinsics.shape != (*batch, 3, 3):
        raise ValueError(
            f"intrinsics: got shape {list(intrinsics.shape)}, expected {[*batch, 3, 3]} "
            f"(the batch of depth {list(depth.shape)})"
        )
    if extrinsics.shape != (*batch, 4, 4):
        raise ValueError(
            f"extrinsics: got shape {list(extrinsics.shape)}, expected {[*batch, 4, 4]} "
            f"(the batch of depth {list(depth.shape)})"
        )


def back_project(
    depth: torch.Tensor,
    intrinsics: torch.Tensor,
    extrinsics: torch.Tensor,
    *,
    convention: CameraConvention = "opengl",
) -> torch.Tensor:
    """Every pixel of a depth frame as a world-frame point.

    Args:
        depth: ``[*, H, W]`` metres along the optical axis.
        intrinsics: ``[*, 3, 3]`` pinhole matrix ``K`` (skew allowed).
        extrinsics: ``[*, 4, 4]`` camera-to-world transform.

    Keyword Args:
        convention: camera axes, ``"opengl"`` (MuJoCo, looks along -z, y up) or
            ``"opencv"`` (looks along +z, y down).

    Returns:
        ``[*, H, W, 3]`` world points (NaN / inf where the depth is).

    Examples:
        >>> import torch
        >>> K = torch.tensor([[50.0, 0, 31.5], [0, 50.0, 31.5], [0, 0, 1]])
        >>> E = torch.eye(4); E[2, 3] = 1.0           # camera 1 m above the origin, looking down
        >>> p = back_project(torch.ones(64, 64), K, E)
        >>> p.shape, round(float(p[..., 2].max()), 6)
        (torch.Size([64, 64, 3]), 0.0)
    """
    check_camera(depth, intrinsics, extrinsics)
    h, w = depth.shape[-2:]
    dtype = depth.dtype if depth.dtype.is_floating_point else torch.float32
    depth = depth.to(dtype)
    k = intrinsics.to(dtype)
    e = extrinsics.to(dtype)
    v, u = torch.meshgrid(
        torch.arange(h, dtype=dtype, device=depth.device),
        torch.arange(w, dtype=dtype, device=depth.device),
        indexing="ij",
    )
    fx, fy = k[..., 0, 0, None, None], k[..., 1, 1, None, None]
    cx, cy = k[..., 0, 2, None, None], k[..., 1, 2, None, None]
    skew = k[..., 0, 1, None, None]
    yn = (v - cy) / fy
    xn = (u - cx - skew * yn) / fx
    if convention == "opengl":
        cam = torch.stack([xn * depth, -yn * depth, -depth], -1)
    elif convention == "opencv":
        cam = torch.stack([xn * depth, yn * depth, depth], -1)
    else:
        raise ValueError(f"convention: got {convention!r}, expected 'opengl' or 'opencv'")
    # [*, H*W, 3] @ R^T as one batched matmul (a 3x3 matmul per pixel is ~5x slower)
    world = torch.matmul(cam.reshape(*cam.shape[:-3], h * w, 3), e[..., :3, :3].transpose(-1, -2))
    world = world + e[..., None, :3, 3]
    return world.reshape(cam.shape)


def crop_windows(
    n: int,
    size: tuple[int, int],
    crop: tuple[int, int],
    *,
    random: bool,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Top-left corners ``(top [n], left [n])`` of ``n`` crop windows of ``crop = (h, w)``
    in images of ``size = (H, W)``: uniform over the valid ones (``random``) or centred.

    Raises:
        ValueError: a crop larger than the image.

    Examples:
        >>> top, left = crop_windows(2, (64, 48), (56, 40), random=False)
        >>> top.tolist(), left.tolist()
        ([4, 4], [4, 4])
        >>> images = torch.arange(2 * 64 * 48.0).reshape(2, 1, 64, 48)
        >>> out = crop_at(images, top, left, (56, 40))
        >>> out.shape, bool((out[1, 0] == images[1, 0, 4:60, 4:44]).all())
        (torch.Size([2, 1, 56, 40]), True)
    """
    (height, width), (h, w) = size, crop
    if h > height or w > width:
        raise ValueError(f"crop: got images of {height} x {width}, expected at least {h} x {w}")
    if random:
        top = torch.randint(0, height - h + 1, (n,), generator=generator)
        left = torch.randint(0, width - w + 1, (n,), generator=generator)
    else:
        top = torch.full((n,), (height - h) // 2)
        left = torch.full((n,), (width - w) // 2)
    return top.to(device), left.to(device)


def crop_at(
    images: torch.Tensor, top: torch.Tensor, left: torch.Tensor, crop: tuple[int, int]
) -> torch.Tensor:
    """``images [n, C, H, W]``, windows ``[n]`` -> ``[n, C, h, w]`` (any dtype, one gather)."""
    h, w = crop
    n, device = images.shape[0], images.device
    rows = (top[:, None] + torch.arange(h, device=device))[:, :, None]  # [n, h, 1]
    cols = (left[:, None] + torch.arange(w, device=device))[:, None, :]  # [n, 1, w]
    out = images[torch.arange(n, device=device)[:, None, None], :, rows, cols]  # [n, h, w, C]
    return out.permute(0, 3, 1, 2).contiguous()
