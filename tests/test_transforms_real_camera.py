"""Real-camera preprocessing: undistortion, hole filling, INTER_AREA resizing, view fusion.

The distorted frames are made here with the Brown-Conrady model written in numpy (not
with OpenCV), so that OpenCV's undistortion is checked against an independent model.
"""

import numpy as np
import pytest
import torch

cv2 = pytest.importorskip("cv2")

from dipole_trl.transforms import back_project, depth_to_point_cloud  # noqa: E402
from dipole_trl.transforms.frame_ops import (  # noqa: E402
    decimate_depth,
    fill_depth_holes,
    square_resize,
    undistort_frame,
)
from dipole_trl.transforms.real_camera import CameraPipeline  # noqa: E402

H, W = 240, 320
K = np.array([[400.0, 0.0, 159.5], [0.0, 400.0, 119.5], [0.0, 0.0, 1.0]])
DIST = np.array([-0.28, 0.09, 0.001, -0.0015, 0.0])  # a wide-angle lens (k1, k2, p1, p2, k3)
TOL = 1e-3  # 1 mm: the simulator's frames land on their plane within this (test_transforms)


def _distort(xn, yn, dist):
    k1, k2, p1, p2, k3 = dist
    r2 = xn * xn + yn * yn
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    return xd, yd


def _undistort_points(xd, yd, dist, iterations=50):
    """Inverts the model by fixed-point iteration (what a pinhole ray each pixel sees)."""
    xn, yn = xd.copy(), yd.copy()
    for _ in range(iterations):
        ex, ey = _distort(xn, yn, dist)
        xn, yn = xn - (ex - xd), yn - (ey - yd)
    return xn, yn


def _camera_pose():
    """Camera-to-world (OpenCV axes: z forward, y down) 1 m above a floor, tilted 10 degrees."""
    a = np.deg2rad(10.0)
    look_down = np.diag([1.0, -1.0, -1.0])  # z_cam -> -z_world
    tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    e = np.eye(4)
    e[:3, :3] = look_down @ tilt
    e[:3, 3] = (0.0, 0.0, 1.0)
    return e


def _plane_depth(k, e, dist=None, plane_z=0.0, h=H, w=W):
    """Depth (z along the optical axis) of the floor z = plane_z seen through ``k`` (+ lens)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    xd, yd = (u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1]
    xn, yn = (xd, yd) if dist is None else _undistort_points(xd, yd, dist)
    ray = np.stack([xn, yn, np.ones_like(xn)], -1) @ e[:3, :3].T  # world direction, z_cam = 1
    depth = (plane_z - e[2, 3]) / ray[..., 2]
    return depth.astype(np.float32)


def _points(depth, k, e):
    pts = depth_to_point_cloud(
        torch.from_numpy(np.ascontiguousarray(depth)),
        torch.tensor(k, dtype=torch.float32),
        torch.tensor(e, dtype=torch.float32),
        num_points=2048,
        convention="opencv",
        generator=torch.Generator().manual_seed(0),
        on_empty="zeros",
    )
    return pts


def _pixels(depth, k, e):
    return back_project(
        torch.from_numpy(np.ascontiguousarray(depth)).double(),
        torch.tensor(k, dtype=torch.float64),
        torch.tensor(e, dtype=torch.float64),
        convention="opencv",
    )


def test_undistorted_frame_back_projects_onto_the_plane():
    e = _camera_pose()
    distorted = _plane_depth(K, e, DIST)
    truth = _pixels(_plane_depth(K, e), K, e)  # what an ideal pinhole sees at each pixel
    # ignoring the lens, a pixel's point is put on the pinhole ray, not on the ray it saw
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    xn, yn = _undistort_points((u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], DIST)
    seen = np.stack([xn, yn, np.ones_like(xn)], -1) * distorted[..., None] @ e[:3, :3].T + e[:3, 3]
    raw = _pixels(distorted, K, e)
    assert (raw - torch.from_numpy(seen)).norm(dim=-1).max() > 20 * TOL
    _, depth = undistort_frame(K, DIST, depth=distorted)
    inside = torch.from_numpy(depth > 0)
    assert inside.float().mean() > 0.8
    assert (_pixels(depth, K, e) - truth).norm(dim=-1)[inside].max() < TOL
    assert _points(depth, K, e)[:, 2].abs().max() < TOL  # on the floor, as simulated frames
    assert np.isfinite(depth).all()
    # pincushion: corners of the pinhole frame fall outside the sensor: depth 0, no point
    _, cushion = undistort_frame(K, [0.3, 0.0, 0.0, 0.0], depth=_plane_depth(K, e))
    assert cushion[0, 0] == 0 and cushion[H // 2, W // 2] > 0


def test_undistort_keeps_colour_and_depth_registered():
    e = _camera_pose()
    distorted = _plane_depth(K, e, DIST)
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = (np.clip(distorted, 0, 2) * 100).astype(np.uint8)  # colour encodes depth
    rgb_u, depth_u = undistort_frame(K, DIST, rgb=rgb, depth=distorted)
    inside = depth_u > 0
    # bilinear colour vs nearest depth of the same map: within a pixel's depth gradient
    assert np.abs(rgb_u[..., 0][inside].astype(float) - depth_u[inside] * 100).max() <= 2.0
    with pytest.raises(ValueError, match="distortion: got"):
        undistort_frame(K, [0.1, 0.2], depth=distorted)
    with pytest.raises(ValueError, match="rgb is"):
        undistort_frame(K, DIST, rgb=rgb[:100], depth=distorted)


@pytest.mark.parametrize("method", ["median", "inpaint"])
def test_small_holes_are_filled_on_the_plane_large_ones_stay_empty(method):
    e = _camera_pose()
    depth = _plane_depth(K, e)
    holed = depth.copy()
    rng = np.random.default_rng(42)
    for y, x in zip(rng.integers(10, H - 10, 40), rng.integers(10, 180, 40)):
        holed[y : y + 2, x : x + 3] = 0.0  # sensor dropouts read 0
    holed[5:8, 5:8] = np.nan
    holed[150:200, 200:260] = 0.0  # a large hole (a dark object): not to be invented
    out = fill_depth_holes(holed, method, max_hole_area=64)
    small = (holed == 0) | np.isnan(holed)
    small[150:200, 200:260] = False
    assert np.isfinite(out[small]).all()
    assert np.isnan(out[150:200, 200:260]).all()
    pts = _points(out, K, e)
    assert pts[:, 2].abs().max() < TOL
    masked = fill_depth_holes(holed, "mask")
    assert np.isnan(masked[small]).all() and np.array_equal(
        masked[~np.isnan(masked)], holed[np.isfinite(holed) & (holed > 0)]
    )


def test_square_resize_uses_inter_area_and_moves_the_principal_point():
    # a blob at a known 3D point, rendered at full size; its centroid after resizing
    # must be where the returned matrix projects the point
    k = np.array([[300.0, 0.0, 170.0], [0.0, 300.0, 110.0], [0.0, 0.0, 1.0]])
    p = np.array([0.12, -0.05, 1.0])
    u, v = k[0, 0] * p[0] / p[2] + k[0, 2], k[1, 1] * p[1] / p[2] + k[1, 2]
    yy, xx = np.mgrid[0:H, 0:W]
    blob = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 6.0**2))
    img = np.repeat((blob * 255).round().astype(np.uint8)[..., None], 3, -1)
    out, k2 = square_resize(img, 60, k)
    assert out.shape == (3, 60, 60) and out.dtype == np.uint8
    g = out[0].astype(float)
    cy, cx = (np.indices(g.shape) * g).reshape(2, -1).sum(1) / g.sum()
    assert abs(cx - (k2[0, 0] * p[0] / p[2] + k2[0, 2])) < 0.05
    assert abs(cy - (k2[1, 1] * p[1] / p[2] + k2[1, 2])) < 0.05
    side = min(H, W)
    crop = img[:, (W - side) // 2 : (W - side) // 2 + side]
    area = cv2.resize(crop, (60, 60), interpolation=cv2.INTER_AREA)
    assert np.array_equal(out.transpose(1, 2, 0), area)
    same = np.random.default_rng(0).integers(0, 255, (3, 60, 60), dtype=np.uint8)
    assert np.array_equal(square_resize(same, 60)[0], same)  # simulator frames: untouched
    with pytest.raises(TypeError, match="uint8"):
        square_resize(img.astype(np.float32), 60)


def test_decimated_depth_keeps_the_exact_rays():
    e = _camera_pose()
    depth = _plane_depth(K, e)
    for stride in (2, 3, 4):
        d, k = decimate_depth(depth, K, stride)
        assert d.shape == (len(range(stride // 2, H, stride)), len(range(stride // 2, W, stride)))
        assert _points(d, k, e)[:, 2].abs().max() < 1e-5


def _view(eye, target):
    """OpenCV camera-to-world looking from ``eye`` at ``target`` (world z up)."""
    f = np.asarray(target, float) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, [0, 0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)  # image down
    e = np.eye(4)
    e[:3, :3] = np.stack([r, d, f], 1)
    e[:3, 3] = eye
    return e


def test_pipeline_fuses_two_distorted_cameras_into_one_cloud():
    e1 = _view(np.array([-0.6, 0.0, 0.8]), [-0.2, 0.0, 0.0])
    e2 = _view(np.array([0.6, 0.0, 0.8]), [0.2, 0.0, 0.0])
    d1, d2 = _plane_depth(K, e1, DIST), _plane_depth(K, e2, DIST)
    rgb = np.stack([np.full((H, W, 3), 10, np.uint8), np.full((H, W, 3), 200, np.uint8)])
    pipe = CameraPipeline(
        64,
        1024,
        workspace=([-0.5, -0.5, -0.05], [0.5, 0.5, 0.05]),
        distortion=DIST,
        hole_filling="median",
        convention="opencv",
        rgb_camera=1,
        seed=0,
    )
    image, pts = pipe(rgb, np.stack([d1, d2]), np.stack([K, K]), np.stack([e1, e2]))
    assert image.shape == (3, 64, 64) and int(image.float().mean()) == 200  # camera 1's image
    assert pts.shape == (1024, 3) and pts[:, 2].abs().max() < TOL
    # each camera sees mostly its own side: the fused cloud covers both
    assert (pts[:, 0] < -0.3).sum() > 50 and (pts[:, 0] > 0.3).sum() > 50
    single = CameraPipeline(64, 1024, distortion=DIST, convention="opencv", seed=0)
    one = single.points(d1, K, e1)
    assert (one[:, 0] > 0.3).sum() < (pts[:, 0] > 0.3).sum()
    # the seeded sampler restarts from its seed
    pipe.reset_generator()
    again = pipe(rgb, np.stack([d1, d2]), np.stack([K, K]), np.stack([e1, e2]))[1]
    assert torch.equal(again, pts)


def test_pipeline_refuses_mismatched_frames():
    pipe = CameraPipeline(32, 64)
    e = _camera_pose()
    with pytest.raises(
        ValueError, match=r"depth: got \[120, 160\] pixels, its image has \[240, 320\]"
    ):
        pipe(np.zeros((H, W, 3), np.uint8), np.ones((120, 160), np.float32), K, e)
    with pytest.raises(ValueError, match="intrinsics"):
        pipe.points(np.ones((2, H, W), np.float32), K, np.stack([e, e]))
    with pytest.raises(ValueError, match="intrinsics: got"):
        pipe.points(np.ones((H, W), np.float32), np.zeros((3, 3)), e)


@pytest.mark.parametrize("module", ["frame_ops", "real_camera"])
def test_docstring_examples_run(module):
    import doctest
    import importlib

    mod = importlib.import_module(f"dipole_trl.transforms.{module}")
    failed, attempted = doctest.testmod(mod)
    assert attempted > 0 and failed == 0


def test_the_frame_steps_stay_importable_from_real_camera():
    from dipole_trl.transforms import frame_ops, real_camera

    for name in frame_ops.__all__:
        assert getattr(real_camera, name) is getattr(frame_ops, name)
