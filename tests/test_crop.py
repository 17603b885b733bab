"""Diffusion Policy's crop inside the policy: random windows in training, the centre at
inference, RGB and depth through one window, and a config that refuses what cannot be."""

from __future__ import annotations

import pytest
import torch
from _policy_utils import make_obs, make_small_policy

from dipole_trl import DiffusionLoss, keys
from dipole_trl.configs.policy import ConfigError, PolicyConfig
from dipole_trl.modules.crop import ImageCrop


def _coded(n: int, size: int = 16) -> torch.Tensor:
    """``[n, 3, size, size]`` uint8 images whose pixel (y, x) holds ``y * size + x`` mod 256."""
    code = torch.arange(size * size).reshape(size, size) % 256
    return code.to(torch.uint8).expand(n, 3, size, size).clone()


def test_training_crops_are_true_windows_that_vary_and_depth_shares_them():
    torch.manual_seed(0)
    rgb = _coded(64)
    depth = rgb[:, 0].float() / 10.0  # the same code, in "metres"
    out, out_depth = ImageCrop(10)(rgb, depth)
    assert out.shape == (64, 3, 10, 10) and out.dtype == torch.uint8
    top_left = out[:, 0, 0, 0].long()
    top, left = top_left // 16, top_left % 16
    assert top.max() <= 6 and left.max() <= 6  # inside the frame
    assert len(set(top_left.tolist())) > 10  # random, one window per image
    expected = torch.stack(
        [rgb[i, :, t : t + 10, s : s + 10] for i, (t, s) in enumerate(zip(top, left))]
    )
    assert torch.equal(out, expected)
    assert torch.equal(out_depth, out[:, 0].float() / 10.0)  # the RGB's window


def test_eval_crop_is_the_centre_and_seeded_training_repeats():
    crop = ImageCrop(10).eval()
    out, _ = crop(_coded(3).reshape(1, 3, 3, 16, 16))  # [*B, C, H, W] with *B = (1, 3)
    assert out.shape == (1, 3, 3, 10, 10)
    assert (out[..., 0, 0, 0] == 3 * 16 + 3).all()  # offset (16 - 10) // 2 = 3
    crop.train()
    torch.manual_seed(1)
    a, _ = crop(_coded(8))
    torch.manual_seed(1)
    b, _ = crop(_coded(8))
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="at least"):
        ImageCrop(20)(_coded(1))
    with pytest.raises(ValueError, match="depth"):
        ImageCrop(8)(_coded(2), torch.zeros(3, 16, 16))


def test_config_resolves_and_refuses_crop_size():
    assert PolicyConfig.for_model("dipole").encoder.crop_size == 0  # the paper: no augmentation
    assert "crop_size" not in PolicyConfig.for_model("pc_dp3").to_dict()  # no image
    with pytest.raises(ConfigError, match="crop_size.*'pc_dp3' model has no such option"):
        PolicyConfig.for_model("pc_dp3", crop_size=28)
    with pytest.raises(ConfigError, match=r"crop_size: got 40.*image_size=32"):
        PolicyConfig.for_model("dipole", image_size=32, crop_size=40)
    with pytest.raises(ConfigError, match=r"crop_size: got 28.*ResNet-18 needs 32 x 32 px"):
        PolicyConfig.for_model("rgb_resnet18", image_size=64, crop_size=28)
    assert PolicyConfig.for_model("rgbd_vit", image_size=32, crop_size=24).encoder.crop_size == 24
    cfg = PolicyConfig.for_model("rgb_resnet18", image_size=40, crop_size=32)
    assert PolicyConfig.from_dict(cfg.to_dict()).encoder.crop_size == 32
    old = {k: v for k, v in cfg.to_dict().items() if k != "crop_size"}  # an older checkpoint
    assert PolicyConfig.from_dict(old).encoder.crop_size == 0


def test_policy_sees_only_the_centre_at_inference_and_random_windows_in_training():
    torch.manual_seed(0)
    policy = make_small_policy("dipole", image_size=40, crop_size=32).eval()
    obs = make_obs(image_size=40, generator=torch.Generator().manual_seed(0))
    border = obs.clone()
    frame = border[keys.RGB_KEY]
    centre = frame[..., 4:36, 4:36].clone()
    frame.zero_()
    frame[..., 4:36, 4:36] = centre  # only pixels outside the centre window changed
    with torch.no_grad():
        assert torch.equal(policy.encode(obs), policy.encode(border))
        policy.train()
        torch.manual_seed(2)
        first = policy.encode(obs)
        second = policy.encode(obs)
    assert not torch.allclose(first, second)  # a new window each call


def test_cropped_training_reaches_the_image_encoder_and_the_rgbd_vit_builds_at_the_crop():
    torch.manual_seed(0)
    policy = make_small_policy("rgbd_vit", crop_size=24).train()
    obs = make_obs(generator=torch.Generator().manual_seed(0))
    policy.set_normalization(
        {
            keys.ACTION_KEY: {"min": -torch.ones(9), "max": torch.ones(9)},
            keys.PROPRIO_KEY: {"min": -3 * torch.ones(9), "max": 3 * torch.ones(9)},
        }
    )
    loss = DiffusionLoss(policy)(obs)["loss_diffusion"]
    loss.backward()
    grads = [p.grad for p in policy.obs_encoder.rgb_encoder.parameters() if p.grad is not None]
    assert grads and sum(g.abs().sum() for g in grads) > 0
    assert policy.obs_encoder.rgb_encoder.image_size == 24
