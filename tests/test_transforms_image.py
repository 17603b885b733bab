"""Tests of ImageResize / RandomCrop (dtype kept, intrinsics follow, env and buffer use)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from test_transforms import WS, _assert_on_scene, _intrinsics, _make_env
from torchrl.envs import SerialEnv, TransformedEnv
from torchrl.envs.transforms import Compose
from torchrl.envs.utils import check_env_specs

from dipole_trl.data import DemonstrationWriter, load_demonstrations
from dipole_trl.keys import ACTION_KEY, DEPTH_KEY, INTRINSICS_KEY, POINT_CLOUD_KEY, RGB_KEY
from dipole_trl.transforms import (
    DepthToPointCloud,
    ImageResize,
    RandomCrop,
    back_project,
    resize_intrinsics,
)


def test_resize_keeps_uint8_and_matches_float_resize():
    g = torch.Generator().manual_seed(0)
    img = torch.randint(0, 256, (2, 3, 3, 64, 80), dtype=torch.uint8, generator=g)
    out = ImageResize(32, 40)._apply_transform(img)
    assert out.shape == (2, 3, 3, 32, 40) and out.dtype == torch.uint8
    ref = F.interpolate(
        img.reshape(-1, 3, 64, 80).float(), size=(32, 40), mode="bilinear", antialias=True
    )
    assert (out.reshape(-1, 3, 32, 40).float() - ref).abs().max() <= 0.5 + 1e-4
    const = torch.full((3, 64, 80), 200, dtype=torch.uint8)
    assert (ImageResize(17, 23)._apply_transform(const) == 200).all()


def test_depth_resize_is_nearest_and_has_no_channel_dim():
    depth = torch.rand(4, 48, 64)
    out = ImageResize(24, 32, interpolation="nearest", channel_dim=False)._apply_transform(depth)
    assert out.shape == (4, 24, 32)
    assert torch.isin(out, depth).all()  # never an interpolated (mixed) depth


def test_resized_intrinsics_keep_rays_through_the_same_image_points():
    k = _intrinsics(48, 64).float()
    k2 = resize_intrinsics(k, (48, 64), (24, 40))
    pts = back_project(torch.ones(24, 40), k2, torch.eye(4))  # camera frame, depth 1
    u = k[0, 0] * pts[..., 0] / -pts[..., 2] + k[0, 2]
    v = -k[1, 1] * pts[..., 1] / -pts[..., 2] + k[1, 2]
    uu = (torch.arange(40) + 0.5) * (64 / 40) - 0.5
    vv = (torch.arange(24) + 0.5) * (48 / 24) - 0.5
    assert torch.allclose(u, uu.expand(24, 40), atol=1e-4)
    assert torch.allclose(v, vv[:, None].expand(24, 40), atol=1e-4)
    # nearest: output pixel i reads input pixel floor(i / s) = 2 i, and its ray goes there
    k3 = resize_intrinsics(k, (48, 64), (24, 32), sampling="nearest")
    pts = back_project(torch.ones(24, 32), k3, torch.eye(4))
    u = k[0, 0] * pts[..., 0] / -pts[..., 2] + k[0, 2]
    assert torch.allclose(u, 2.0 * torch.arange(32).float().expand(24, 32), atol=1e-4)


def test_resize_in_env_then_point_cloud():
    t = Compose(
        ImageResize(24, 32),
        ImageResize(
            24,
            32,
            in_keys=[DEPTH_KEY],
            interpolation="nearest",
            channel_dim=False,
            intrinsics_key=INTRINSICS_KEY,
        ),
        DepthToPointCloud(64, workspace=WS, seed=0),
    )
    env = TransformedEnv(SerialEnv(2, _make_env), t)
    check_env_specs(env)
    roll = env.rollout(2)
    assert roll[RGB_KEY].shape == (2, 2, 3, 24, 32) and roll[RGB_KEY].dtype == torch.uint8
    assert roll[DEPTH_KEY].shape == (2, 2, 24, 32)
    _assert_on_scene(roll[POINT_CLOUD_KEY])  # rescaled K + resized depth still land on the scene


def _coded(n, h=20, w=24):
    """Images whose pixel (r, c) holds r * w + c (int32) in every channel."""
    code = (torch.arange(h)[:, None] * w + torch.arange(w)).int()
    return code.expand(n, 3, h, w).clone()


def test_random_crop_is_a_true_crop_with_random_offsets():
    x = _coded(64)
    crop = RandomCrop(16, 18, seed=0)
    out = crop._apply_transform(x)
    assert out.shape == (64, 3, 16, 18) and out.dtype == torch.int32
    top, left = out[:, 0, 0, 0] // 24, out[:, 0, 0, 0] % 24
    for i in range(64):
        assert torch.equal(out[i], x[i, :, top[i] : top[i] + 16, left[i] : left[i] + 18])
    assert top.unique().numel() > 2 and left.unique().numel() > 2  # offsets vary per image
    assert torch.equal(RandomCrop(16, 18, seed=0)._apply_transform(x), out)  # seeded


def test_random_crop_eval_is_centred_and_env_specs_pass():
    crop = RandomCrop(16, 18).eval()
    out = crop._apply_transform(_coded(2))
    assert out[0, 0, 0, 0] == 2 * 24 + 3
    env = TransformedEnv(_make_env(), RandomCrop(40, 56).eval())
    check_env_specs(env)
    assert env.reset()[RGB_KEY].shape == (3, 40, 56)
    with pytest.raises(ValueError, match="at least"):
        RandomCrop(30, 30)._apply_transform(torch.zeros(3, 20, 40))


def test_random_crop_on_buffer_samples_keeps_storage_uint8(tmp_path):
    with DemonstrationWriter(tmp_path / "ds") as w:
        w.add_episode(
            TensorDict(
                {
                    RGB_KEY: torch.randint(0, 256, (10, 3, 32, 32), dtype=torch.uint8),
                    ACTION_KEY: torch.randn(10, 2),
                },
                [10],
            )
        )
    rb = load_demonstrations(
        tmp_path / "ds",
        horizon=4,
        n_obs_steps=2,
        batch_size=6,
        transform=RandomCrop(28, 28, seed=0),
    )
    s = rb.sample()
    assert s[RGB_KEY].shape == (6, 2, 3, 28, 28) and s[RGB_KEY].dtype == torch.uint8
    assert rb.storage[0][RGB_KEY].shape == (3, 32, 32)
