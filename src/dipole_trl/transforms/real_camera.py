"""Real RGB-D cameras -> the policy's observation: undistort, fill holes, resize, fuse views.

A simulated camera is an ideal pinhole with a depth value at every pixel; a real one is
not. :class:`CameraPipeline` holds one set of options for the steps, each optional, that
bring real frames to what :func:`~dipole_trl.transforms.depth_to_point_cloud` and the
image encoder expect, and applies them in this order::

    rgb uint8 [H, W, 3] or [3, H, W] ─ undistort (linear) ─────────── square_resize ─> [3, S, S]
    depth [H, W] (m, 0 / NaN = none) ─ undistort (nearest) ─ fill_depth_holes ─ decimate_depth ─┐
    intrinsics [3, 3] + distortion ────────── K kept (undistorted onto the same K) ─────────────┤
    extrinsics [4, 4] camera-to-world ──────────────────────────────────────────────────────────┤
                                     V cameras ──> depth_to_point_cloud(fuse_views=True) ─> [N, 3]

Each step is a function of ``frame_ops.py`` (which says why each is done as it is):
:func:`undistort_frame`, :func:`fill_depth_holes`, :func:`square_resize`,
:func:`decimate_depth`; they are importable from here too. The importers
(:mod:`dipole_trl.data.importers`) and the deployment runner
(:class:`dipole_trl.deploy.PolicyRunner`) call the same :class:`CameraPipeline`, so a
policy sees at deployment what it was trained on.

Needs ``opencv-python-headless``: ``pip install -e ".[data]"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from dipole_trl.transforms.frame_ops import (
    HoleFilling,
    _hwc,
    _numpy,
    decimate_depth,
    decode_image,
    fill_depth_holes,
    square_depth,
    square_resize,
    undistort_frame,
)
from dipole_trl.transforms.point_cloud import CameraConvention, Workspace, depth_to_point_cloud

__all__ = [
    "CameraPipeline",
    "HoleFilling",
    "decimate_depth",
    "decode_image",
    "fill_depth_holes",
    "square_depth",
    "square_resize",
    "undistort_frame",
]


@dataclass
class CameraPipeline:
    """Raw RGB-D frames of one or more cameras -> ``(rgb [3, S, S], points [N, 3])``.

    The steps of the module docstring with one set of options; the importers and the
    deployment runner hold one each, so that training and deployment see the same
    observation.

    Args:
        image_size: ``S``, side of the policy's image (``policy.image_size``).
        num_points: ``N``, points of the cloud (``policy.num_points``).

    Keyword Args:
        workspace: world-frame crop box ``(low_xyz, high_xyz)``; ``None`` keeps all.
        distortion: OpenCV coefficients per camera (a list of ``V`` sequences, or one
            sequence for every camera); ``None``: the cameras are pinholes.
        hole_filling: :func:`fill_depth_holes` method (``"none"`` for simulated depth).
        max_hole_area, hole_kernel_size: its options.
        depth_stride: :func:`decimate_depth` stride (1: every pixel).
        convention: camera axes of the extrinsics, ``"opengl"`` (MuJoCo, the benchmark)
            or ``"opencv"`` (most real-camera calibrations, robosuite).
        min_depth, max_depth: valid depth range in metres.
        rgb_camera: which camera's image goes to the image encoder.
        seed: seeds the farthest-point-sampling generator (first point of each frame).
            The benchmark's env seeds it with the env seed; ``None``: torch's global RNG.

    Examples:
        >>> import numpy as np, torch
        >>> K = np.array([[50.0, 0, 31.5], [0, 50.0, 31.5], [0, 0, 1]], np.float32)
        >>> E = np.eye(4, dtype=np.float32); E[2, 3] = 1.0        # 1 m above the floor
        >>> pipe = CameraPipeline(32, 128, seed=0)
        >>> rgb, pts = pipe(np.zeros((64, 64, 3), np.uint8), np.ones((64, 64), np.float32), K, E)
        >>> rgb.shape, pts.shape, float(pts[:, 2].abs().max()) < 1e-5
        (torch.Size([3, 32, 32]), torch.Size([128, 3]), True)
    """

    image_size: int
    num_points: int
    workspace: Workspace | None = None
    distortion: Sequence | None = None
    hole_filling: HoleFilling = "none"
    max_hole_area: int = 64
    hole_kernel_size: int = 5
    depth_stride: int = 1
    convention: CameraConvention = "opengl"
    min_depth: float = 0.0
    max_depth: float | None = 10.0
    rgb_camera: int = 0
    seed: int | None = None
    _generator: torch.Generator | None = field(default=None, init=False, repr=False)

    def reset_generator(self) -> None:
        """Restarts the point sampler's generator from ``seed``."""
        self._generator = None if self.seed is None else torch.Generator().manual_seed(self.seed)

    def _distortion_of(self, view: int, views: int):
        if self.distortion is None:
            return None
        coeffs = list(self.distortion)
        if coeffs and np.ndim(coeffs[0]) == 0:  # one set for all cameras
            return coeffs
        if len(coeffs) != views:
            raise ValueError(
                f"distortion: got {len(coeffs)} sets of coefficients for {views} cameras"
            )
        return coeffs[view]

    def image(self, rgb, intrinsics=None, distortion=None) -> torch.Tensor:
        """One camera's colour frame -> uint8 ``[3, S, S]`` (undistorted, centre square, area-resized)."""
        rgb_np = _hwc(_numpy(rgb))
        if rgb_np.dtype != np.uint8:
            raise TypeError(f"rgb: got dtype {rgb_np.dtype}, expected uint8")
        if distortion is not None:
            if intrinsics is None:
                raise ValueError("rgb: undistorting needs the camera's intrinsics")
            rgb_np, _ = undistort_frame(intrinsics, distortion, rgb=rgb_np)
        out, _ = square_resize(rgb_np, self.image_size)
        return torch.from_numpy(out)

    def depth(self, depth, intrinsics, distortion=None) -> tuple[np.ndarray, np.ndarray]:
        """One camera's depth -> ``(depth [H', W'] float32, K' [3, 3])`` ready to back-project."""
        d = _numpy(depth).astype(np.float32, copy=False)
        if distortion is not None:
            _, d = undistort_frame(intrinsics, distortion, depth=d)
        d = fill_depth_holes(
            d,
            self.hole_filling,
            max_hole_area=self.max_hole_area,
            kernel_size=self.hole_kernel_size,
            min_depth=self.min_depth,
        )
        return decimate_depth(d, intrinsics, self.depth_stride)

    def points(self, depth, intrinsics, extrinsics) -> torch.Tensor:
        """Depth ``[H, W]`` or ``[V, H, W]`` + cameras -> float32 ``[N, 3]`` world points (views fused)."""
        depth = _numpy(depth)
        k = _numpy(intrinsics)
        e = _numpy(extrinsics)
        views = depth.ndim == 3
        depth, k, e = (depth, k, e) if views else (depth[None], k[None], e[None])
        v = depth.shape[0]
        if k.shape != (v, 3, 3) or e.shape != (v, 4, 4):
            raise ValueError(
                f"cameras: depth {list(depth.shape)} needs intrinsics [{v}, 3, 3] and extrinsics "
                f"[{v}, 4, 4], got {list(k.shape)} and {list(e.shape)}"
            )
        frames = [self.depth(depth[i], k[i], self._distortion_of(i, v)) for i in range(v)]
        if len({f[0].shape for f in frames}) > 1:
            raise ValueError(
                f"depth: the {v} cameras give frames of sizes {[f[0].shape for f in frames]}; "
                "fusing needs one size (set depth_stride per camera size, or resize upstream)"
            )
        d = torch.from_numpy(np.stack([f[0] for f in frames]))
        kk = torch.from_numpy(np.stack([f[1] for f in frames]))
        ee = torch.from_numpy(e.astype(np.float32))
        if self._generator is None and self.seed is not None:
            self.reset_generator()
        pts = depth_to_point_cloud(
            d if v > 1 else d[0],
            kk if v > 1 else kk[0],
            ee if v > 1 else ee[0],
            num_points=self.num_points,
            workspace=self.workspace,
            generator=self._generator,
            min_depth=self.min_depth,
            max_depth=self.max_depth,
            convention=self.convention,
            on_empty="zeros",
            fuse_views=v > 1,
        )
        return pts

    def __call__(self, rgb, depth, intrinsics, extrinsics) -> tuple[torch.Tensor, torch.Tensor]:
        """``rgb [H, W, 3] / [3, H, W]`` (or ``[V, ...]``), ``depth [H, W]`` (or ``[V, H, W]``),
        ``intrinsics [(V,) 3, 3]``, ``extrinsics [(V,) 4, 4]`` -> ``(uint8 [3, S, S], [N, 3])``."""
        depth_np = _numpy(depth)
        views = depth_np.shape[0] if depth_np.ndim == 3 else 0
        rgb_np = _numpy(rgb)
        if views:
            if rgb_np.ndim != 4 or rgb_np.shape[0] != views:
                raise ValueError(
                    f"rgb: got shape {list(rgb_np.shape)}, expected [{views}, H, W, 3] or "
                    f"[{views}, 3, H, W] for depth {list(depth_np.shape)}"
                )
            rgb_np = rgb_np[self.rgb_camera]
            k_rgb = _numpy(intrinsics)[self.rgb_camera]
            dist = self._distortion_of(self.rgb_camera, views)
        else:
            k_rgb, dist = _numpy(intrinsics), self._distortion_of(0, 1)
        hw_rgb = _hwc(rgb_np).shape[:2]
        hw_depth = depth_np.shape[-2:]
        if tuple(hw_rgb) != tuple(hw_depth):
            raise ValueError(
                f"depth: got {list(hw_depth)} pixels, its image has {list(hw_rgb)}; depth must be "
                "registered to the colour frame (same size)"
            )
        image = self.image(rgb_np, k_rgb, dist)
        return image, self.points(depth_np, intrinsics, extrinsics)
