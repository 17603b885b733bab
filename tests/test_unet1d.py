import pytest
import torch

from dipole_trl.modules import ConditionalUnet1D


@pytest.mark.parametrize("global_cond_dim", [0, 192, 960])
def test_parameter_count_pins_the_architecture(global_cond_dim):
    unet = ConditionalUnet1D(
        9,
        global_cond_dim,
        diffusion_step_embed_dim=128,
        down_dims=(256, 512, 1024),
        kernel_size=5,
        n_groups=8,
    )
    assert sum(p.numel() for p in unet.parameters()) == 62_993_545 + 14_336 * global_cond_dim


def test_film_scale_and_bias_per_block():
    unet = ConditionalUnet1D(9, 10, down_dims=(16, 32, 64))
    blocks = [m for m in unet.modules() if hasattr(m, "cond_encoder")]
    assert len(blocks) == 12  # 2 per level: 3 down, 1 mid, 2 up
    for b in blocks:
        assert b.cond_encoder[-1].out_features == 2 * b.out_channels
        assert b.cond_encoder[-1].in_features == 128 + 10


def test_forward_shapes_and_condition_matters():
    torch.manual_seed(0)
    unet = ConditionalUnet1D(9, 12, down_dims=(16, 32, 64))
    x = torch.randn(3, 8, 9)
    out = unet(x, torch.tensor([0, 10, 99]), torch.randn(3, 12))
    assert out.shape == (3, 8, 9)
    out_scalar_t = unet(x, 5, torch.zeros(3, 12))
    assert not torch.allclose(out_scalar_t, unet(x, 5, torch.ones(3, 12)))
    assert not torch.allclose(out_scalar_t, unet(x, 50, torch.zeros(3, 12)))


def test_horizon_must_divide():
    unet = ConditionalUnet1D(2, 4, down_dims=(16, 32, 64))
    with pytest.raises(ValueError, match="horizon 6 must be divisible by 4"):
        unet(torch.randn(1, 6, 2), 0, torch.randn(1, 4))


def test_condition_cache_gives_the_same_prediction():
    torch.manual_seed(0)
    unet = ConditionalUnet1D(9, 24, down_dims=(16, 32, 64))
    x, g = torch.randn(3, 8, 9), torch.randn(3, 24)
    cache = unet.condition_cache(g)
    for t in (0, 37, 99):
        reference_film = torch.cat([unet.diffusion_step_encoder(torch.tensor([t] * 3)), g], -1)
        block = unet.down_modules[0][0]
        direct = block.cond_encoder(reference_film)  # Mish -> Linear on [e_t, g], the reference way
        step = torch.nn.functional.mish(unet.diffusion_step_encoder(torch.tensor([t] * 3)))
        torch.testing.assert_close(
            torch.nn.functional.linear(step, block.cond_encoder[1].weight[:, :128]) + cache[0],
            direct,
        )
        torch.testing.assert_close(unet(x, t, cond_cache=cache), unet(x, t, g))
    with pytest.raises(ValueError, match="pass global_cond or cond_cache"):
        unet(x, 0)
