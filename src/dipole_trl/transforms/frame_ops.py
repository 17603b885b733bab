"""The real-camera steps, one frame at a time: undistort, fill depth holes, resize, decimate.

A simulated camera is an ideal pinhole with a depth value at every pixel; a real one is
not. These functions bring one real frame to what
:func:`~dipole_trl.transforms.depth_to_point_cloud` and the image encoder expect;
:class:`~dipole_trl.transforms.CameraPipeline` (``real_camera.py``) applies them in order
with one set of options.

* :func:`undistort_frame`: ``cv2.initUndistortRectifyMap`` + ``cv2.remap`` onto the same
  ``K``, bilinear for colour and nearest for depth (a bilinear depth invents points
  between an object and the table behind it); pixels that map outside the frame get
  depth 0 (no point).
* :func:`fill_depth_holes`: real depth has holes (0 or NaN: glare, dark or transparent
  surfaces, shadows of the projector). ``"mask"`` turns them into NaN so that no point
  comes from them; ``"median"`` fills each small hole with the median of its valid
  neighbours; ``"inpaint"`` uses ``cv2.inpaint`` (Navier-Stokes: on float32 depth
  OpenCV 5.1's Telea method returned values far off the surface, NS within 0.1 mm).
  Holes larger than ``max_hole_area`` pixels are always left empty: an invented
  surface there is worse than none.
* :func:`square_resize`: the centre square of the image, resized with ``INTER_AREA``
  (the resampling that averages the pixels it shrinks, so uint8 frames do not alias),
  with the intrinsics of the result.
* :func:`decimate_depth`: keep every ``stride``-th depth pixel (row and column), with
  the exact intrinsics of the kept pixels; a cheaper point cloud from a large frame.
* :func:`square_depth`: the centre square of a depth map, nearest-resized (for policies
  that read the depth image itself).
* :func:`decode_image`: an encoded (PNG, JPEG) colour image -> uint8 ``[H, W, 3]``.

Depth keeps its own resolution and intrinsics until back-projection: resizing a depth
map would either mix depths across edges or shift rays by a fraction of a pixel, and
back-projecting at the camera's resolution is exact.

Needs ``opencv-python-headless``: ``pip install -e ".[data]"``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch

try:
    import cv2
except ImportError:  # pragma: no cover - exercised only without the extra
    cv2 = None

__all__ = [
    "HoleFilling",
    "decimate_depth",
    "decode_image",
    "fill_depth_holes",
    "square_depth",
    "square_resize",
    "undistort_frame",
]

HoleFilling = Literal["none", "mask", "median", "inpaint"]


def _cv2():
    if cv2 is None:
        raise ImportError(
            "real-camera preprocessing needs OpenCV: pip install -e '.[data]' "
            "(opencv-python-headless)"
        )
    return cv2


def _numpy(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _hwc(rgb: np.ndarray, name: str = "rgb") -> np.ndarray:
    """``[H, W, 3]`` or ``[3, H, W]`` uint8 -> ``[H, W, 3]``."""
    if rgb.ndim == 3 and rgb.shape[-1] == 3:
        return rgb
    if rgb.ndim == 3 and rgb.shape[0] == 3:
        return np.ascontiguousarray(rgb.transpose(1, 2, 0))
    raise ValueError(f"{name}: got shape {list(rgb.shape)}, expected [H, W, 3] or [3, H, W]")


def _check_k(intrinsics: np.ndarray, name: str = "intrinsics") -> np.ndarray:
    k = np.asarray(intrinsics, dtype=np.float64)
    if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError(
            f"{name}: got {k.tolist() if k.size <= 9 else list(k.shape)}, expected a finite 3x3 "
            "pinhole matrix with fx, fy > 0"
        )
    return k


def undistort_frame(
    intrinsics,
    distortion,
    *,
    rgb=None,
    depth=None,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Removes lens distortion from a colour and / or depth frame, keeping the matrix ``K``.

    Args:
        intrinsics: ``[3, 3]`` pinhole matrix of the (distorted) camera.
        distortion: OpenCV coefficients ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])``.

    Keyword Args:
        rgb: uint8 ``[H, W, 3]`` (or ``[3, H, W]``), resampled bilinearly.
        depth: float ``[H, W]`` metres, resampled with the nearest pixel; pixels whose
            source falls outside the frame become 0 (no point).

    Returns:
        ``(rgb [H, W, 3] or None, depth [H, W] float32 or None)`` on the same ``K``: the
        undistorted frames are what an ideal pinhole camera with ``K`` would see.

    Examples:
        >>> import numpy as np
        >>> K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
        >>> _, d = undistort_frame(K, [-0.2, 0.05, 0, 0], depth=np.ones((48, 64), np.float32))
        >>> d.shape, d.dtype, float(d[24, 32])
        ((48, 64), dtype('float32'), 1.0)
    """
    cv = _cv2()
    k = _check_k(intrinsics)
    dist = np.asarray(distortion, dtype=np.float64).reshape(-1)
    if dist.size not in (4, 5, 8, 12, 14) or not np.isfinite(dist).all():
        raise ValueError(
            f"distortion: got {dist.tolist()}, expected 4, 5, 8, 12 or 14 finite OpenCV "
            "coefficients (k1, k2, p1, p2[, k3, ...])"
        )
    frames = [x for x in (rgb, depth) if x is not None]
    if not frames:
        raise ValueError("undistort_frame: give rgb=, depth= or both")
    rgb_np = None if rgb is None else _hwc(_numpy(rgb))
    depth_np = None if depth is None else _numpy(depth).astype(np.float32)
    shapes = {
        name: x.shape[:2] for name, x in (("rgb", rgb_np), ("depth", depth_np)) if x is not None
    }
    if len(set(shapes.values())) > 1:
        raise ValueError(f"undistort_frame: rgb is {shapes['rgb']} and depth {shapes['depth']}")
    h, w = next(iter(shapes.values()))
    map1, map2 = cv.initUndistortRectifyMap(k, dist, None, k, (w, h), cv.CV_32FC1)
    out_rgb = out_depth = None
    if rgb_np is not None:
        out_rgb = cv.remap(rgb_np, map1, map2, cv.INTER_LINEAR, borderMode=cv.BORDER_CONSTANT)
    if depth_np is not None:
        out_depth = cv.remap(
            depth_np, map1, map2, cv.INTER_NEAREST, borderMode=cv.BORDER_CONSTANT, borderValue=0
        )
    return out_rgb, out_depth


def fill_depth_holes(
    depth,
    method: HoleFilling = "median",
    *,
    max_hole_area: int = 64,
    kernel_size: int = 5,
    iterations: int = 4,
    min_depth: float = 0.0,
) -> np.ndarray:
    """Fills small holes of a depth map (or masks them); large holes stay empty.

    A hole pixel is non-finite or ``<= min_depth`` (sensors write 0 where they measured
    nothing). Connected holes of more than ``max_hole_area`` pixels are never filled.

    Args:
        depth: ``[H, W]`` metres.
        method: ``"mask"`` (every hole NaN: no point from it), ``"median"`` (each small
            hole pixel takes the median of the valid pixels in its ``kernel_size``
            window, repeated ``iterations`` times so that fills grow inwards),
            ``"inpaint"`` (``cv2.inpaint``, Navier-Stokes, radius ``kernel_size // 2``) or
            ``"none"`` (returned as float32, untouched).

    Keyword Args:
        max_hole_area: largest hole (pixels, 8-connected) that is filled.
        kernel_size: odd window side of the median, inpainting radius ``// 2``.
        iterations: median passes.
        min_depth: depths at or below it are holes.

    Returns:
        float32 ``[H, W]``; every hole that was not filled is NaN.

    Examples:
        >>> import numpy as np
        >>> d = np.full((32, 32), 0.8, np.float32); d[10:12, 10:12] = 0; d[20:, 20:] = 0
        >>> out = fill_depth_holes(d, "median", max_hole_area=16)
        >>> float(out[10, 10]), bool(np.isnan(out[25, 25]))     # small hole filled, large kept
        (0.800000011920929, True)
    """
    cv = _cv2()
    d = _numpy(depth).astype(np.float32, copy=True)
    if d.ndim != 2:
        raise ValueError(f"depth: got shape {list(d.shape)}, expected [H, W]")
    if method not in HoleFilling.__args__:
        raise ValueError(f"method: got {method!r}, expected one of {HoleFilling.__args__}")
    if kernel_size < 3 or kernel_size % 2 == 0:
        raise ValueError(f"kernel_size: got {kernel_size}, expected an odd number >= 3")
    if method == "none":
        return d
    hole = ~np.isfinite(d) | (d <= min_depth)
    d[hole] = np.nan
    if method == "mask" or not hole.any():
        return d
    count, labels, stats, _ = cv.connectedComponentsWithStats(hole.astype(np.uint8), connectivity=8)
    small = np.zeros(count, dtype=bool)
    small[1:] = stats[1:, cv.CC_STAT_AREA] <= max_hole_area
    fill = small[labels] & hole
    if not fill.any():
        return d
    if method == "inpaint":
        valid = np.nan_to_num(d, nan=0.0)
        painted = cv.inpaint(valid, fill.astype(np.uint8), kernel_size // 2, cv.INPAINT_NS)
        d[fill] = painted[fill]
        return d
    r = kernel_size // 2
    for _ in range(iterations):
        todo = np.isnan(d) & fill
        if not todo.any():
            break
        padded = np.pad(d, r, constant_values=np.nan)
        windows = np.lib.stride_tricks.sliding_window_view(padded, (kernel_size, kernel_size))
        rows, cols = np.nonzero(todo)
        patch = windows[rows, cols].reshape(rows.size, -1)
        has = np.isfinite(patch).any(1)
        med = np.full(rows.size, np.nan, dtype=np.float32)
        if has.any():
            med[has] = np.nanmedian(patch[has], axis=1)
        d[rows, cols] = med  # all pixels of one pass read the map before the pass
    return d


def square_resize(rgb, size: int, intrinsics=None) -> tuple[np.ndarray, np.ndarray | None]:
    """The centre square of a uint8 image, resized to ``size x size`` with ``INTER_AREA``.

    Args:
        rgb: uint8 ``[H, W, 3]`` or ``[3, H, W]``.
        size: the side of the output (the policy's ``image_size``).
        intrinsics: optional ``[3, 3]`` of ``rgb``; the matrix of the output is returned.

    Returns:
        ``(uint8 [3, size, size], K [3, 3] float32 or None)``. A square frame of side
        ``size`` comes back unchanged (the simulator's frames).

    Examples:
        >>> import numpy as np
        >>> img, K = square_resize(np.zeros((48, 64, 3), np.uint8), 24,
        ...                        np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]]))
        >>> img.shape, K[0].tolist()
        ((3, 24, 24), [30.0, 0.0, 11.5])
    """
    cv = _cv2()
    img = _hwc(_numpy(rgb))
    if img.dtype != np.uint8:
        raise TypeError(f"rgb: got dtype {img.dtype}, expected uint8")
    if size < 1:
        raise ValueError(f"size: got {size}, expected a positive number of pixels")
    h, w = img.shape[:2]
    side = min(h, w)
    y0, x0 = (h - side) // 2, (w - side) // 2
    crop = img[y0 : y0 + side, x0 : x0 + side]
    out = crop if side == size else cv.resize(crop, (size, size), interpolation=cv.INTER_AREA)
    k_out = None
    if intrinsics is not None:
        k = _check_k(intrinsics).copy()
        k[0, 2] -= x0
        k[1, 2] -= y0
        s = size / side
        k[:2, :] *= s
        k[0, 2] += 0.5 * s - 0.5  # area resizing aligns pixel edges: centres move by (s-1)/2
        k[1, 2] += 0.5 * s - 0.5
        k_out = k.astype(np.float32)
    return np.ascontiguousarray(out.transpose(2, 0, 1)), k_out


def square_depth(depth, size: int) -> np.ndarray:
    """The centre square of a depth map resized to ``size x size`` by the nearest pixel.

    For policies that read the depth image itself (the RGB-D baselines), cut like
    :func:`square_resize` cuts the colour frame; nearest sampling keeps measured depths
    (no depth mixed across an edge). A square frame of side ``size`` comes back unchanged.

    Examples:
        >>> import numpy as np
        >>> square_depth(np.ones((48, 64), np.float32), 24).shape
        (24, 24)
    """
    cv = _cv2()
    d = _numpy(depth).astype(np.float32, copy=False)
    if d.ndim != 2:
        raise ValueError(f"depth: got shape {list(d.shape)}, expected [H, W]")
    h, w = d.shape
    side = min(h, w)
    y0, x0 = (h - side) // 2, (w - side) // 2
    crop = d[y0 : y0 + side, x0 : x0 + side]
    if side == size:
        return np.ascontiguousarray(crop)
    return cv.resize(crop, (size, size), interpolation=cv.INTER_NEAREST_EXACT)


def decode_image(data: bytes, where: str = "image") -> np.ndarray:
    """An encoded (PNG, JPEG) colour image -> uint8 ``[H, W, 3]`` RGB (``cv2.imdecode``)."""
    cv = _cv2()
    img = cv.imdecode(np.frombuffer(data, np.uint8), cv.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{where}: {len(data)} bytes that OpenCV cannot decode as an image")
    return cv.cvtColor(img, cv.COLOR_BGR2RGB)


def decimate_depth(depth, intrinsics, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Every ``stride``-th depth pixel, from the centre of each ``stride x stride`` block.

    Output pixel ``i`` is input pixel ``i * stride + stride // 2``, so the matrix of the
    result is exact: ``f' = f / stride``, ``c' = (c - stride // 2) / stride``.

    Examples:
        >>> import numpy as np
        >>> d, K = decimate_depth(np.ones((48, 64)), np.array([[60.0, 0, 31.5], [0, 60.0, 23.5],
        ...                                                    [0, 0, 1]]), 2)
        >>> d.shape, K[0].tolist()
        ((24, 32), [30.0, 0.0, 15.25])
    """
    d = _numpy(depth)
    k = _check_k(intrinsics).copy()
    if stride < 1:
        raise ValueError(f"stride: got {stride}, expected >= 1")
    if stride == 1:
        return d.astype(np.float32, copy=False), k.astype(np.float32)
    o = stride // 2
    out = d[o::stride, o::stride]
    k[:2, :2] /= stride
    k[:2, 2] = (k[:2, 2] - o) / stride
    return np.ascontiguousarray(out, dtype=np.float32), k.astype(np.float32)
