"""Depth image -> world-frame point cloud: back-projection, workspace crop, FPS.

DIPOLE's geometric observation (paper, Appendix A): the depth frame of the RGB-D camera
is back-projected through the pinhole intrinsics ``K`` and the camera-to-world
extrinsics, cropped to a world-frame workspace box, and downsampled to ``N`` (4,096)
points by farthest point sampling.

Back-projection and its camera conventions (``"opengl"``, MuJoCo's; ``"opencv"``) are
:func:`dipole_trl.geometry.back_project`'s, re-exported here.

Invalid pixels (NaN, inf, ``<= min_depth``, ``> max_depth``) and points outside the
workspace never reach the output. When a frame keeps fewer than ``N`` points, all of
them are returned first (in FPS order) and then repeated cyclically to fill ``N`` slots;
``num_valid`` (``return_details=True``, or the transform's ``num_valid_key``) says how
many are real. A frame with no point left raises ``ValueError`` unless
``on_empty="zeros"`` asks for an all-zero cloud with ``num_valid == 0``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.transforms import Transform

from dipole_trl.geometry import CameraConvention, back_project, check_camera
from dipole_trl.keys import (
    DEPTH_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
)
from dipole_trl.transforms.fps import FPSBackend, _fps_torch_batched, farthest_point_sampling

__all__ = [
    "CameraConvention",
    "back_project",  # dipole_trl.geometry's, where point-cloud users find it
    "depth_to_point_cloud",
    "DepthToPointCloud",
    "PointCloudSample",
    "Workspace",
]

Workspace = tuple[Sequence[float] | torch.Tensor, Sequence[float] | torch.Tensor]


class PointCloudSample(NamedTuple):
    """What :func:`depth_to_point_cloud` returns with ``return_details=True``."""

    points: torch.Tensor
    """float32 ``[*, N, 3]`` world-frame points."""
    colors: torch.Tensor | None
    """float32 ``[*, N, 3]`` RGB of each point in 0..1 (``None`` without ``rgb``)."""
    num_valid: torch.Tensor
    """int64 ``[*]``: how many of the ``N`` points are distinct real points."""


def _valid_mask(
    depth: torch.Tensor,
    points: torch.Tensor,
    workspace: Workspace | None,
    min_depth: float,
    max_depth: float | None,
) -> torch.Tensor:
    mask = torch.isfinite(depth) & (depth > min_depth)
    if max_depth is not None:
        mask &= depth <= max_depth
    if workspace is not None:
        low = torch.as_tensor(workspace[0], dtype=points.dtype, device=points.device)
        high = torch.as_tensor(workspace[1], dtype=points.dtype, device=points.device)
        if low.shape != (3,) or high.shape != (3,) or bool((low > high).any()):
            raise ValueError(
                f"workspace: got low={low.tolist()} high={high.tolist()}, expected two "
                "xyz triples with low <= high"
            )
        mask &= ((points >= low) & (points <= high)).all(-1)
    return mask


def depth_to_point_cloud(
    depth: torch.Tensor,
    intrinsics: torch.Tensor,
    extrinsics: torch.Tensor,
    *,
    num_points: int,
    workspace: Workspace | None = None,
    generator: torch.Generator | None = None,
    rgb: torch.Tensor | None = None,
    min_depth: float = 0.0,
    max_depth: float | None = 10.0,
    convention: CameraConvention = "opengl",
    fps_backend: FPSBackend = "auto",
    on_empty: Literal["raise", "zeros"] = "raise",
    fuse_views: bool = False,
    return_details: bool = False,
) -> torch.Tensor | PointCloudSample:
    """Back-projects depth frames, crops them to a workspace and samples ``num_points`` by FPS.

    Paper: DIPOLE, Appendix A (back-project, crop to the workspace, FPS to 4,096 points).

    Args:
        depth: ``[*, H, W]`` float depth in metres along the optical axis.
        intrinsics: ``[*, 3, 3]`` pinhole matrix ``K``.
        extrinsics: ``[*, 4, 4]`` camera-to-world transform (may differ per frame).

    Keyword Args:
        num_points: ``N``, points per output cloud.
        workspace: ``(low_xyz, high_xyz)`` world-frame box; points outside are dropped
            (bounds inclusive). ``None`` keeps every valid pixel.
        generator: draws the first FPS point of each frame; a seeded generator makes
            the output deterministic.
        rgb: optional ``[*, 3, H, W]`` frame (uint8 0..255 or float 0..1) of the same
            camera; the colour of each sampled pixel is returned in ``colors``.
        min_depth, max_depth: valid depth range, ``(min_depth, max_depth]``; ``None``
            disables the far limit.
        convention: ``"opengl"`` (MuJoCo) or ``"opencv"`` camera axes (module docstring).
        fps_backend: ``"auto"`` (``fpsample`` on CPU, batched torch elsewhere),
            ``"fpsample"`` or ``"torch"``.
        on_empty: a frame without any valid point raises (``"raise"``) or yields zeros
            with ``num_valid == 0`` (``"zeros"``).
        fuse_views: the last batch dim holds ``V`` cameras of one scene (depth
            ``[*, V, H, W]``, intrinsics ``[*, V, 3, 3]``, extrinsics ``[*, V, 4, 4]``,
            rgb ``[*, V, 3, H, W]``): their points are pooled in the world frame before
            the crop and FPS, giving one cloud ``[*, N, 3]`` per scene.
        return_details: return a :class:`PointCloudSample` (points, colors, num_valid)
            instead of the points alone.

    Returns:
        float32 ``[*, N, 3]`` world points, or a :class:`PointCloudSample`.

    Raises:
        ValueError: shapes disagree, or a frame keeps no point and ``on_empty="raise"``.

    Examples:
        >>> import torch
        >>> K = torch.tensor([[50.0, 0, 31.5], [0, 50.0, 31.5], [0, 0, 1]])
        >>> E = torch.eye(4); E[2, 3] = 1.0            # 1 m above a floor at z = 0
        >>> depth = torch.ones(2, 64, 64)              # two frames
        >>> depth[1, :8] = float("nan")                # invalid pixels are dropped
        >>> g = torch.Generator().manual_seed(0)
        >>> pc = depth_to_point_cloud(depth, K.expand(2, 3, 3), E.expand(2, 4, 4),
        ...                           num_points=256, generator=g)
        >>> pc.shape, float(pc[..., 2].abs().max()) < 1e-6
        (torch.Size([2, 256, 3]), True)
    """
    check_camera(depth, intrinsics, extrinsics)
    if num_points <= 0:
        raise ValueError(f"num_points: got {num_points}, expected a positive integer")
    if on_empty not in ("raise", "zeros"):
        raise ValueError(f"on_empty: got {on_empty!r}, expected 'raise' or 'zeros'")
    if fuse_views and depth.ndim < 3:
        raise ValueError(
            f"depth: got shape {list(depth.shape)}, expected [*, V, H, W] with fuse_views=True"
        )
    h, w = depth.shape[-2:]
    cam_batch = depth.shape[:-2]
    batch = cam_batch[:-1] if fuse_views else cam_batch
    if rgb is not None and rgb.shape != (*cam_batch, 3, h, w):
        raise ValueError(f"rgb: got shape {list(rgb.shape)}, expected {[*cam_batch, 3, h, w]}")
    pix = h * w * (cam_batch[-1] if fuse_views else 1)  # candidate points per output cloud
    depth = depth if depth.dtype.is_floating_point else depth.float()
    points = back_project(depth, intrinsics, extrinsics, convention=convention)
    mask = _valid_mask(depth, points, workspace, min_depth, max_depth)

    flat_pts = points.reshape(-1, pix, 3).float()
    flat_mask = mask.reshape(-1, pix)
    frames = flat_pts.shape[0]
    counts = flat_mask.sum(-1)
    index = torch.zeros(frames, num_points, dtype=torch.long, device=depth.device)

    backend = fps_backend
    if backend == "auto":
        backend = "fpsample" if depth.device.type == "cpu" else "torch"
    full = (counts >= num_points).nonzero().flatten().tolist()
    if backend == "torch" and full:
        # One batched FPS over all full frames: valid points moved to the front (stable
        # sort), padded to the largest count, the rest masked.
        sel = torch.tensor(full, device=depth.device)
        sel_mask = flat_mask[sel]
        order = torch.argsort((~sel_mask).to(torch.uint8), dim=1, stable=True)
        order = order[:, : int(counts[sel].max())]
        pts_c = torch.gather(flat_pts[sel], 1, order.unsqueeze(-1).expand(-1, -1, 3))
        mask_c = torch.gather(sel_mask, 1, order)
        start = torch.multinomial(mask_c.float().cpu(), 1, generator=generator).squeeze(1)
        local = _fps_torch_batched(pts_c, mask_c, num_points, start)
        index[sel] = torch.gather(order, 1, local)
        done = set(full)
        todo = [f for f in range(frames) if f not in done]
    else:
        todo = range(frames)
    for f in todo:
        n = int(counts[f])
        if n == 0:
            if on_empty == "raise":
                where = f"frame {[int(i) for i in torch.unravel_index(torch.tensor(f), batch)] if batch else []}"
                raise ValueError(
                    f"depth: {where} has no valid point (finite depth in ({min_depth}, "
                    f"{max_depth}] inside workspace {workspace}); pass on_empty='zeros' "
                    "for an all-zero cloud with num_valid == 0"
                )
            continue
        valid = flat_mask[f].nonzero().flatten()
        order = farthest_point_sampling(
            flat_pts[f, valid], min(n, num_points), backend=backend, generator=generator
        )
        if n < num_points:  # all real points first, then repeated cyclically
            order = order[torch.arange(num_points, device=order.device) % n]
        index[f] = valid[order.to(valid.device)]

    empty = counts == 0
    out = torch.gather(flat_pts, 1, index.unsqueeze(-1).expand(-1, -1, 3))
    out[empty] = 0.0
    out = out.reshape(*batch, num_points, 3)
    if not return_details:
        return out
    colors = None
    if rgb is not None:
        flat_rgb = (rgb.movedim(-3, -4) if fuse_views else rgb).reshape(-1, 3, pix)
        colors = torch.gather(flat_rgb, 2, index.unsqueeze(1).expand(-1, 3, -1)).transpose(1, 2)
        colors = colors.float() / 255.0 if not rgb.dtype.is_floating_point else colors.float()
        colors[empty] = 0.0
        colors = colors.reshape(*batch, num_points, 3)
    num_valid = counts.clamp(max=num_points).reshape(batch)
    return PointCloudSample(out, colors, num_valid)


class DepthToPointCloud(Transform):
    """TorchRL transform: depth + camera -> world-frame point cloud (:func:`depth_to_point_cloud`).

    Reads ``depth [*B, H, W]``, ``intrinsics [*B, 3, 3]`` and ``extrinsics [*B, 4, 4]``
    and writes float32 ``[*B, N, 3]``. Works on env steps and resets (no history dim),
    on replay-buffer samples with a history dim (``[B, To, H, W]`` -> ``[B, To, N, 3]``)
    and inside ``Compose``.

    Args:
        num_points: ``N`` (paper: 4,096).

    Keyword Args:
        workspace: world-frame crop box ``(low_xyz, high_xyz)``.
        in_keys: ``(depth, intrinsics, extrinsics)`` keys.
        out_key: where the points go.
        rgb_key: if given, the per-point colour of this ``[*B, 3, H, W]`` frame is
            written to ``color_key`` (the early-fusion ablation).
        color_key: key of the per-point colours (float32 0..1).
        num_valid_key: if given, the number of real (non-repeated) points, int64 ``[*B]``.
        min_depth, max_depth, convention, fps_backend, on_empty, fuse_views: as in
            :func:`depth_to_point_cloud` (``fuse_views=True``: one cloud from the ``V``
            cameras of ``[*B, V, H, W]`` depth, written as ``[*B, N, 3]``).
        seed: seeds the transform's own generator (first FPS point), for determinism;
            ``None`` uses torch's global generator.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from dipole_trl.keys import DEPTH_KEY, INTRINSICS_KEY, EXTRINSICS_KEY, POINT_CLOUD_KEY
        >>> K = torch.tensor([[50.0, 0, 31.5], [0, 50.0, 31.5], [0, 0, 1]])
        >>> E = torch.eye(4); E[2, 3] = 1.0
        >>> td = TensorDict({DEPTH_KEY: torch.ones(4, 2, 64, 64),
        ...                  INTRINSICS_KEY: K.expand(4, 2, 3, 3),
        ...                  EXTRINSICS_KEY: E.expand(4, 2, 4, 4)}, [4])
        >>> t = DepthToPointCloud(128, workspace=([-1, -1, -0.1], [1, 1, 0.1]), seed=0)
        >>> t(td)[POINT_CLOUD_KEY].shape
        torch.Size([4, 2, 128, 3])
    """

    def __init__(
        self,
        num_points: int = 4096,
        *,
        workspace: Workspace | None = None,
        in_keys: Sequence[NestedKey] = (DEPTH_KEY, INTRINSICS_KEY, EXTRINSICS_KEY),
        out_key: NestedKey = POINT_CLOUD_KEY,
        rgb_key: NestedKey | None = None,
        color_key: NestedKey = POINT_COLOR_KEY,
        num_valid_key: NestedKey | None = None,
        min_depth: float = 0.0,
        max_depth: float | None = 10.0,
        convention: CameraConvention = "opengl",
        fps_backend: FPSBackend = "auto",
        on_empty: Literal["raise", "zeros"] = "raise",
        fuse_views: bool = False,
        seed: int | None = None,
    ) -> None:
        in_keys = list(in_keys)
        if len(in_keys) != 3:
            raise ValueError(
                f"in_keys: got {in_keys}, expected 3 keys (depth, intrinsics, extrinsics)"
            )
        out_keys = [out_key]
        if rgb_key is not None:
            in_keys.append(rgb_key)
            out_keys.append(color_key)
        if num_valid_key is not None:
            out_keys.append(num_valid_key)
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.num_points = int(num_points)
        self.workspace = (
            None
            if workspace is None
            else tuple(torch.as_tensor(b, dtype=torch.float64).tolist() for b in workspace)
        )
        self.rgb_key = rgb_key
        self.color_key = color_key
        self.num_valid_key = num_valid_key
        self.min_depth = min_depth
        self.max_depth = max_depth
        self.convention = convention
        self.fps_backend = fps_backend
        self.on_empty = on_empty
        self.fuse_views = fuse_views
        self.seed = seed
        self._generator: torch.Generator | None = None

    def _get_generator(self) -> torch.Generator | None:
        if self.seed is None:
            return None
        if self._generator is None:
            self._generator = torch.Generator().manual_seed(self.seed)
        return self._generator

    def __getstate__(self):
        state = super().__getstate__()
        state["_generator"] = None  # generators do not pickle (ParallelEnv, deepcopy)
        return state

    def _point_cloud(self, tensordict: TensorDictBase) -> TensorDictBase:
        depth_key, k_key, e_key = self.in_keys[:3]
        depth = tensordict.get(depth_key, default=None)
        if depth is None:
            present = sorted(str(k) for k in tensordict.keys(True, True))
            raise KeyError(
                f"DepthToPointCloud: missing key {depth_key!r}; the input holds {present}"
            )
        intrinsics = tensordict.get(k_key)
        extrinsics = tensordict.get(e_key)
        rgb = tensordict.get(self.rgb_key) if self.rgb_key is not None else None
        result = depth_to_point_cloud(
            depth,
            intrinsics,
            extrinsics,
            num_points=self.num_points,
            workspace=self.workspace,
            generator=self._get_generator(),
            rgb=rgb,
            min_depth=self.min_depth,
            max_depth=self.max_depth,
            convention=self.convention,
            fps_backend=self.fps_backend,
            on_empty=self.on_empty,
            fuse_views=self.fuse_views,
            return_details=True,
        )
        tensordict.set(self.out_keys[0], result.points)
        if self.rgb_key is not None:
            tensordict.set(self.color_key, result.colors)
        if self.num_valid_key is not None:
            tensordict.set(self.num_valid_key, result.num_valid)
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._point_cloud(next_tensordict)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._point_cloud(tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._point_cloud(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        depth_spec = observation_spec[self.in_keys[0]]
        batch = depth_spec.shape[:-3] if self.fuse_views else depth_spec.shape[:-2]
        device = depth_spec.device
        observation_spec[self.out_keys[0]] = Unbounded(
            shape=(*batch, self.num_points, 3), dtype=torch.float32, device=device
        )
        if self.rgb_key is not None:
            observation_spec[self.color_key] = Bounded(
                0.0, 1.0, shape=(*batch, self.num_points, 3), dtype=torch.float32, device=device
            )
        if self.num_valid_key is not None:
            observation_spec[self.num_valid_key] = Bounded(
                0, self.num_points, shape=batch, dtype=torch.int64, device=device
            )
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_points={self.num_points}, workspace={self.workspace}, "
            f"in_keys={self.in_keys}, out_keys={self.out_keys})"
        )
