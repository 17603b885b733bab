"""Tests of dipole_trl.transforms: back-projection, crop, FPS, DepthToPointCloud."""

from __future__ import annotations

import math

import fpsample
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Composite, LazyTensorStorage, TensorDictReplayBuffer, Unbounded
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.transforms import Compose, RenameTransform
from torchrl.envs.utils import check_env_specs

from dipole_trl.keys import (
    DEPTH_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
    RGB_KEY,
)
from dipole_trl.transforms import (
    DepthToPointCloud,
    back_project,
    depth_to_point_cloud,
    farthest_point_sampling,
    fps_coverage,
)

H, W = 48, 64


# ----------------------------------------------------------------- synthetic cameras
def _intrinsics(h: int = H, w: int = W, fovy: float = 60.0) -> torch.Tensor:
    """MuJoCo's pinhole: f = (H/2)/tan(fovy/2) on both axes, centre (W-1)/2, (H-1)/2."""
    f = (h / 2) / math.tan(math.radians(fovy) / 2)
    return torch.tensor(
        [[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]], dtype=torch.float64
    )


def _look_at(eye, target) -> torch.Tensor:
    """Camera-to-world in the OpenGL/MuJoCo convention (looks along -z, y up)."""
    eye = torch.tensor(eye, dtype=torch.float64)
    fwd = torch.tensor(target, dtype=torch.float64) - eye
    fwd = fwd / fwd.norm()
    up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    if torch.linalg.cross(fwd, up).norm() < 1e-6:
        up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    x = torch.linalg.cross(fwd, up)
    x = x / x.norm()
    y = torch.linalg.cross(x, fwd)
    e = torch.eye(4, dtype=torch.float64)
    e[:3, 0], e[:3, 1], e[:3, 2], e[:3, 3] = x, y, -fwd, eye
    return e


def _render(k, e, *, plane_z=0.0, box=None, h=H, w=W):
    """Ray-traced depth (along the optical axis) of a floor at ``plane_z`` and a box.

    Returns ``depth [H, W]`` and a label map (0 floor, 1 box, -1 nothing).
    """
    v, u = torch.meshgrid(
        torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij"
    )
    xn = (u - k[0, 2]) / k[0, 0]
    yn = (v - k[1, 2]) / k[1, 1]
    ray_c = torch.stack([xn, -yn, -torch.ones_like(xn)], -1)  # depth 1 along the axis
    ray_w = ray_c @ e[:3, :3].T
    o = e[:3, 3]
    t_plane = (plane_z - o[2]) / ray_w[..., 2]
    t_plane = torch.where(t_plane > 0, t_plane, torch.inf)
    depth, label = t_plane.clone(), torch.where(torch.isfinite(t_plane), 0, -1)
    if box is not None:
        lo, hi = (
            torch.tensor(box[0], dtype=torch.float64),
            torch.tensor(box[1], dtype=torch.float64),
        )
        with np.errstate(divide="ignore"):
            t1, t2 = (lo - o) / ray_w, (hi - o) / ray_w
        tn = torch.minimum(t1, t2).amax(-1)
        tf = torch.maximum(t1, t2).amin(-1)
        hit = (tn <= tf) & (tn > 0) & (tn < depth)
        depth = torch.where(hit, tn, depth)
        label = torch.where(hit, 1, label)
    return depth, label


CAMERAS = {
    "straight_down": ((0.0, 0.0, 1.0), (0.0, 0.001, 0.0)),
    "tilted": ((0.6, -0.5, 0.7), (0.0, 0.0, 0.0)),
    "moved_tilted": ((-1.2, 0.8, 1.5), (0.3, 0.2, 0.1)),
}
BOX = ((-0.1, -0.1, 0.2), (0.1, 0.15, 0.35))


def _dist_to_box_surface(p, lo, hi):
    lo, hi = torch.tensor(lo, dtype=p.dtype), torch.tensor(hi, dtype=p.dtype)
    outside = (
        torch.maximum(lo - p, torch.zeros_like(p)) + torch.maximum(p - hi, torch.zeros_like(p))
    ).norm(dim=-1)
    inside = torch.minimum(p - lo, hi - p).amin(-1).clamp(min=0)
    return outside + inside


# ------------------------------------------------------------------ back-projection
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_plane_and_box_land_at_true_positions(camera):
    k, e = _intrinsics(), _look_at(*CAMERAS[camera])
    plane_z = 0.05
    depth, label = _render(k, e, plane_z=plane_z, box=BOX)
    pts = back_project(depth.float(), k.float(), e.float())
    floor, on_box = label == 0, label == 1
    assert floor.sum() > 100 and on_box.sum() > 20
    assert (pts[floor][:, 2] - plane_z).abs().max() < 1e-3
    assert _dist_to_box_surface(pts[on_box].double(), *BOX).max() < 1e-3


def test_opencv_convention_matches_opengl():
    k, e = _intrinsics(), _look_at(*CAMERAS["moved_tilted"])
    depth, _ = _render(k, e)
    flip = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))
    a = back_project(depth, k, e, convention="opengl")
    b = back_project(depth, k, e @ flip, convention="opencv")
    fin = torch.isfinite(depth)
    assert torch.allclose(a[fin], b[fin], atol=1e-9)


def test_crop_keeps_exactly_the_points_inside_the_box():
    k, e = _intrinsics(), _look_at(*CAMERAS["tilted"])
    depth, _ = _render(k, e, box=BOX)
    depth = depth.float()
    ws = ((-0.3, -0.2, -0.01), (0.2, 0.3, 0.5))
    every = back_project(depth, k.float(), e.float()).reshape(-1, 3)
    lo, hi = torch.tensor(ws[0]), torch.tensor(ws[1])
    inside = every[torch.isfinite(every).all(-1) & ((every >= lo) & (every <= hi)).all(-1)]
    n = inside.shape[0]
    assert 200 < n < H * W
    out = depth_to_point_cloud(
        depth, k.float(), e.float(), num_points=n, workspace=ws, return_details=True
    )
    assert int(out.num_valid) == n
    # the same set of points, each exactly once
    key = lambda p: sorted(map(tuple, p.round(decimals=5).tolist()))  # noqa: E731
    assert key(out.points) == key(inside)
    few = depth_to_point_cloud(depth, k.float(), e.float(), num_points=64, workspace=ws)
    assert ((few >= lo) & (few <= hi)).all()


def test_invalid_depth_never_reaches_the_output():
    k, e = _intrinsics().float(), _look_at(*CAMERAS["tilted"]).float()
    depth, _ = _render(k.double(), e.double())
    depth = depth.float()
    bad = torch.zeros(H, W, dtype=torch.bool)
    bad[::3, ::2] = True
    values = torch.tensor([float("nan"), float("inf"), -float("inf"), 0.0, -0.5, 50.0])
    depth[bad] = values[torch.arange(int(bad.sum())) % len(values)]
    out = depth_to_point_cloud(depth, k, e, num_points=H * W, max_depth=10.0, return_details=True)
    assert torch.isfinite(out.points).all()
    real = out.points[: int(out.num_valid)]
    assert int(out.num_valid) == int((~bad & torch.isfinite(depth)).sum())
    assert real[:, 2].abs().max() < 1e-3  # every point is on the floor, none from bad pixels


def test_fewer_points_than_requested_are_repeated_and_counted():
    k, e = _intrinsics().float(), _look_at(*CAMERAS["tilted"]).float()
    depth = torch.full((H, W), float("nan"))
    depth[10:13, 20:25] = 1.0  # 15 valid pixels
    out = depth_to_point_cloud(depth, k, e, num_points=100, return_details=True)
    assert int(out.num_valid) == 15
    first = out.points[:15]
    assert torch.unique(first, dim=0).shape[0] == 15
    assert torch.equal(out.points[15:30], first)  # cyclic repetition
    assert torch.isfinite(out.points).all()


def test_empty_frame_raises_or_gives_documented_zeros():
    k, e = _intrinsics().float(), _look_at(*CAMERAS["tilted"]).float()
    depth = torch.ones(2, H, W)
    depth[1] = float("nan")
    with pytest.raises(
        ValueError,
        match=r"frame \(tensor\(1\),\) has no valid point|frame .*1.* has no valid point",
    ):
        depth_to_point_cloud(depth, k.expand(2, 3, 3), e.expand(2, 4, 4), num_points=32)
    out = depth_to_point_cloud(
        depth,
        k.expand(2, 3, 3),
        e.expand(2, 4, 4),
        num_points=32,
        on_empty="zeros",
        return_details=True,
    )
    assert out.num_valid.tolist() == [32, 0]
    assert (out.points[1] == 0).all() and torch.isfinite(out.points).all()
    # a workspace that excludes everything is an empty crop too
    with pytest.raises(ValueError, match="no valid point"):
        depth_to_point_cloud(depth[0], k, e, num_points=8, workspace=((5, 5, 5), (6, 6, 6)))


def test_bad_shapes_name_the_argument():
    k, e = _intrinsics().float(), torch.eye(4)
    with pytest.raises(ValueError, match="intrinsics: got shape"):
        depth_to_point_cloud(torch.ones(2, H, W), k, e.expand(2, 4, 4), num_points=8)
    with pytest.raises(ValueError, match="extrinsics: got shape"):
        depth_to_point_cloud(torch.ones(H, W), k, torch.eye(3), num_points=8)
    with pytest.raises(ValueError, match="workspace"):
        depth_to_point_cloud(torch.ones(H, W), k, e, num_points=8, workspace=((1, 1, 1), (0, 0, 0)))


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
@pytest.mark.parametrize("backend", ["fpsample", "torch"])
def test_batch_shapes_and_determinism(batch, backend):
    k, e = _intrinsics().float(), _look_at(*CAMERAS["moved_tilted"]).float()
    depth, _ = _render(k.double(), e.double(), box=BOX)
    depth = depth.float().expand(*batch, H, W)
    kk, ee = k.expand(*batch, 3, 3), e.expand(*batch, 4, 4)
    run = lambda s: depth_to_point_cloud(  # noqa: E731
        depth,
        kk,
        ee,
        num_points=256,
        generator=torch.Generator().manual_seed(s),
        fps_backend=backend,
    )
    a, b, c = run(0), run(0), run(1)
    assert a.shape == (*batch, 256, 3) and a.dtype == torch.float32
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_point_colors_come_from_the_sampled_pixels():
    k, e = _intrinsics().float(), _look_at(*CAMERAS["straight_down"]).float()
    depth, _ = _render(k.double(), e.double())
    v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    rgb = torch.stack([u, v, torch.full_like(u, 7)]).to(torch.uint8)  # colour encodes the pixel
    out = depth_to_point_cloud(depth.float(), k, e, num_points=64, rgb=rgb, return_details=True)
    uu = (out.colors[:, 0] * 255).round()
    vv = (out.colors[:, 1] * 255).round()
    # re-project the point to its pixel: camera at (0, 0, 1) looking down, f from K
    cam = (out.points - e[:3, 3]) @ e[:3, :3]
    u_hat = cam[:, 0] / -cam[:, 2] * k[0, 0] + k[0, 2]
    v_hat = -cam[:, 1] / -cam[:, 2] * k[1, 1] + k[1, 2]
    assert (u_hat - uu).abs().max() < 1e-2 and (v_hat - vv).abs().max() < 1e-2
    assert torch.allclose(out.colors[:, 2], torch.full((64,), 7 / 255))


# ------------------------------------------------------------------------------ FPS
def test_torch_fps_is_exact_fps():
    pts = torch.rand(3000, 3, generator=torch.Generator().manual_seed(0))
    ours = farthest_point_sampling(pts, 200, backend="torch", start_index=5)
    ref = fpsample.fps_sampling(pts.numpy(), 200, start_idx=5)
    assert ours.tolist() == ref.tolist()


def test_fpsample_backend_coverage_within_1_1x_of_exact():
    g = torch.Generator().manual_seed(1)
    k, e = _intrinsics(96, 128).float(), _look_at(*CAMERAS["moved_tilted"]).float()
    depth, _ = _render(k.double(), e.double(), box=BOX, h=96, w=128)
    pts = back_project(depth.float(), k, e).reshape(-1, 3)
    pts = pts[torch.isfinite(pts).all(-1)]
    pts = pts + 1e-4 * torch.randn(pts.shape, generator=g)  # break grid ties
    fast = farthest_point_sampling(pts, 512, backend="fpsample", start_index=0)
    exact = farthest_point_sampling(pts, 512, backend="torch", start_index=0)
    assert fast.unique().numel() == 512
    assert fps_coverage(pts, pts[fast]) <= 1.1 * fps_coverage(pts, pts[exact])
    # and FPS covers much better than a random subset of the same size
    rand = torch.randperm(pts.shape[0], generator=g)[:512]
    assert fps_coverage(pts, pts[exact]) < 0.7 * fps_coverage(pts, pts[rand])


# ------------------------------------------------------------------------ transform
class _DepthEnv(EnvBase):
    """A camera that moves every step above a floor at z = 0 (plus a box)."""

    def __init__(self, seed: int = 0):
        super().__init__(batch_size=[])
        self.observation_spec = Composite(
            observation=Composite(
                depth=Unbounded((H, W), dtype=torch.float32),
                intrinsics=Unbounded((3, 3), dtype=torch.float32),
                extrinsics=Unbounded((4, 4), dtype=torch.float32),
                rgb=Unbounded((3, H, W), dtype=torch.uint8),
            )
        )
        self.action_spec = Unbounded((2,), dtype=torch.float32)
        self.reward_spec = Unbounded((1,), dtype=torch.float32)
        self._t = 0
        self._seed = seed

    def _obs(self):
        ang = 0.3 * self._t + self._seed
        e = _look_at((math.cos(ang), math.sin(ang), 1.0), (0.0, 0.0, 0.0))
        k = _intrinsics()
        depth, _ = _render(k, e, box=BOX)
        return TensorDict(
            {
                DEPTH_KEY: depth.float(),
                INTRINSICS_KEY: k.float(),
                EXTRINSICS_KEY: e.float(),
                RGB_KEY: torch.full((3, H, W), 100, dtype=torch.uint8),
            },
            [],
        )

    def _reset(self, tensordict=None, **kwargs):
        self._t = 0
        return self._obs()

    def _step(self, tensordict):
        self._t += 1
        out = self._obs()
        out.set("reward", torch.zeros(1))
        out.set("done", torch.zeros(1, dtype=torch.bool))
        out.set("terminated", torch.zeros(1, dtype=torch.bool))
        return out

    def _set_seed(self, seed):
        self._seed = 0 if seed is None else seed % 7


def _make_env():
    return _DepthEnv()


WS = ((-2.0, -2.0, -0.01), (2.0, 2.0, 1.0))


def _assert_on_scene(pc):
    z = pc[..., 2]
    assert torch.isfinite(pc).all()
    on_floor = z.abs() < 1e-3
    on_box = _dist_to_box_surface(pc.double(), *BOX) < 1e-3
    assert (on_floor | on_box).all()


def test_transform_single_env_reset_and_step():
    env = TransformedEnv(_make_env(), DepthToPointCloud(128, workspace=WS, seed=0))
    check_env_specs(env)
    td = env.reset()
    assert td[POINT_CLOUD_KEY].shape == (128, 3)
    _assert_on_scene(td[POINT_CLOUD_KEY])
    roll = env.rollout(3)
    assert roll[POINT_CLOUD_KEY].shape == (3, 128, 3)
    assert roll[("next", *POINT_CLOUD_KEY)].shape == (3, 128, 3)
    _assert_on_scene(roll[("next", *POINT_CLOUD_KEY)])
    # the camera moves: each step's cloud is a different sampling of the scene
    assert not torch.equal(roll[POINT_CLOUD_KEY][0], roll[POINT_CLOUD_KEY][1])


def test_transform_serial_env_with_colour_and_count():
    t = DepthToPointCloud(
        64, workspace=WS, rgb_key=RGB_KEY, num_valid_key=("observation", "num_points")
    )
    env = TransformedEnv(SerialEnv(2, _make_env), t)
    check_env_specs(env)
    roll = env.rollout(2)
    assert roll[POINT_CLOUD_KEY].shape == (2, 2, 64, 3)
    assert torch.allclose(roll[POINT_COLOR_KEY], torch.full((2, 2, 64, 3), 100 / 255))
    assert (roll["observation", "num_points"] == 64).all()


def test_transform_parallel_env():
    env = TransformedEnv(ParallelEnv(2, _make_env), DepthToPointCloud(64, workspace=WS, seed=0))
    try:
        check_env_specs(env)
        _assert_on_scene(env.rollout(2)[POINT_CLOUD_KEY])
    finally:
        env.close()


def _stored_batch(n=6, to=2):
    env = _make_env()
    frames = torch.stack([env._obs() for _ in range(to)]) if to else env._obs()
    return frames.expand(n, *frames.batch_size).clone()


def test_transform_without_env_on_history_dim_and_in_compose():
    td = _stored_batch()  # [6, 2] per-step entries
    td = TensorDict({k: td.get(k) for k in td.keys(True, True)}, [6])
    t = Compose(
        DepthToPointCloud(96, workspace=WS, seed=3),
        RenameTransform([POINT_CLOUD_KEY], [("observation", "pc")], create_copy=True),
    )
    out = t(td)
    assert out["observation", "pc"].shape == (6, 2, 96, 3)
    _assert_on_scene(out[POINT_CLOUD_KEY])
    again = Compose(DepthToPointCloud(96, workspace=WS, seed=3))(td.clone())
    assert torch.equal(again[POINT_CLOUD_KEY], out[POINT_CLOUD_KEY])


def test_transform_in_replay_buffer():
    data = _stored_batch(n=8, to=0)  # [8] steps
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(8), transform=DepthToPointCloud(32, workspace=WS), batch_size=4
    )
    rb.extend(data)
    sample = rb.sample()
    assert sample[POINT_CLOUD_KEY].shape == (4, 32, 3)
    _assert_on_scene(sample[POINT_CLOUD_KEY])
    assert POINT_CLOUD_KEY not in rb.storage[:].keys(True)  # the storage keeps depth only


def test_transform_missing_key_is_named():
    td = TensorDict({INTRINSICS_KEY: torch.eye(3)}, [])
    with pytest.raises(KeyError, match="depth"):
        DepthToPointCloud(8)(td)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_frames_use_the_batched_torch_fps():
    k, e = _intrinsics().float(), _look_at(*CAMERAS["moved_tilted"]).float()
    depth, _ = _render(k.double(), e.double(), box=BOX)
    depth = depth.float().expand(3, H, W).cuda()
    kk, ee = k.expand(3, 3, 3).cuda(), e.expand(3, 4, 4).cuda()
    run = lambda: depth_to_point_cloud(  # noqa: E731
        depth, kk, ee, num_points=256, workspace=WS, generator=torch.Generator().manual_seed(0)
    )
    out = run()
    assert out.device.type == "cuda" and out.shape == (3, 256, 3)
    assert torch.equal(out, run())
    _assert_on_scene(out.cpu())
    cpu = depth_to_point_cloud(depth.cpu(), kk.cpu(), ee.cpu(), num_points=256, workspace=WS)
    pts = back_project(depth[0].cpu(), kk[0].cpu(), ee[0].cpu()).reshape(-1, 3)
    lo, hi = torch.tensor(WS[0]), torch.tensor(WS[1])
    pts = pts[torch.isfinite(pts).all(-1) & ((pts >= lo) & (pts <= hi)).all(-1)]
    assert fps_coverage(pts, out[0].cpu()) <= 1.1 * fps_coverage(pts, cpu[0])


_MJCF = """
<mujoco>
  <visual><quality offsamples="0" shadowsize="512"/><map znear="0.01" zfar="20"/></visual>
  <worldbody>
    <geom type="plane" size="3 3 0.1" pos="0 0 0.02"/>
    <geom type="box" size="0.1 0.08 0.06" pos="0.1 -0.05 0.08"/>
    <camera name="cam" pos="0.9 -0.7 0.8" xyaxes="0.6 0.8 0 -0.45 0.34 0.83" fovy="50"/>
  </worldbody>
</mujoco>
"""


def test_mujoco_rendered_depth_lands_on_the_true_plane_and_box():
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_string(_MJCF)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    try:
        renderer = mujoco.Renderer(model, H, W)
    except Exception as err:  # no GL on this machine
        pytest.skip(f"MuJoCo cannot render here: {err}")
    renderer.enable_depth_rendering()
    renderer.update_scene(data, camera="cam")
    depth = torch.from_numpy(renderer.render().copy())
    renderer.close()
    k = _intrinsics(H, W, float(model.cam_fovy[0])).float()
    e = torch.eye(4)
    e[:3, :3] = torch.from_numpy(data.cam_xmat[0].reshape(3, 3).copy()).float()
    e[:3, 3] = torch.from_numpy(data.cam_xpos[0].copy()).float()
    box = ((0.0, -0.13, 0.02), (0.2, 0.03, 0.14))

    def scene(p):
        return (_dist_to_box_surface(p.double(), *box) < 1e-3) | ((p[..., 2] - 0.02).abs() < 1e-3)

    hit = depth.reshape(-1) < 10.0  # the rest is background, rendered at the far plane
    pts = back_project(depth, k, e).reshape(-1, 3)[hit]
    on_box = _dist_to_box_surface(pts.double(), *box) < 1e-3
    assert on_box.sum() > 30 and hit.float().mean() > 0.9
    assert scene(pts).all()  # every pixel within 1 mm of the true plane or box
    pc = depth_to_point_cloud(
        depth, k, e, num_points=512, generator=torch.Generator().manual_seed(0)
    )
    assert scene(pc).all()  # max_depth=10 m drops the far-plane background


def test_fused_views_pool_cameras_into_one_cloud():
    k = _intrinsics().float()
    eyes = [((0.8, -0.6, 0.7), (0.0, 0.0, 0.2)), ((-0.8, 0.6, 0.7), (0.0, 0.0, 0.2))]
    es = torch.stack([_look_at(*c).float() for c in eyes])
    depths = torch.stack([_render(k.double(), e.double(), box=BOX)[0].float() for e in es])
    rgb = torch.stack([torch.full((3, H, W), 10 * (v + 1), dtype=torch.uint8) for v in range(2)])
    ws = ((-0.5, -0.5, -0.01), (0.5, 0.5, 0.5))
    out = depth_to_point_cloud(
        depths[None],
        k.expand(1, 2, 3, 3),
        es[None],
        num_points=4 * H * W,
        workspace=ws,
        rgb=rgb[None],
        fuse_views=True,
        return_details=True,
    )
    assert out.points.shape == (1, 4 * H * W, 3)
    per_view = [
        int(
            depth_to_point_cloud(
                depths[v], k, es[v], num_points=H * W, workspace=ws, return_details=True
            ).num_valid
        )
        for v in range(2)
    ]
    assert int(out.num_valid[0]) == sum(per_view)  # every valid pixel of both cameras
    _assert_on_scene(out.points[0])
    real = out.colors[0, : int(out.num_valid[0]), 0] * 255
    assert (real.round() == 10).sum() == per_view[0] and (real.round() == 20).sum() == per_view[1]
    # opposite faces of the box are seen, one by each camera
    pts = out.points[0, : int(out.num_valid[0])]
    on_box = _dist_to_box_surface(pts.double(), *BOX) < 1e-3
    assert (pts[on_box][:, 0] < -0.099).any() and (pts[on_box][:, 0] > 0.099).any()
    t = DepthToPointCloud(64, workspace=ws, fuse_views=True, seed=0)
    td = TensorDict(
        {DEPTH_KEY: depths[None], INTRINSICS_KEY: k.expand(1, 2, 3, 3), EXTRINSICS_KEY: es[None]},
        [1],
    )
    assert t(td)[POINT_CLOUD_KEY].shape == (1, 64, 3)
