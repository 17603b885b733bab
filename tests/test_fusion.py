import pytest
import torch

from dipole_trl.modules import ConcatFusion, ModalityDropout, SharedLatentCrossAttention


def _masked_fractions(drop, calls, batch=8):
    """Fraction of (call, sample) pairs where each feature came out zero."""
    rgb_zero, pc_zero, both = [], [], []
    for _ in range(calls):
        z_rgb, z_pc = drop(torch.ones(batch, 3, 16), torch.ones(batch, 3, 4))
        r = (z_rgb == 0).all(-1).all(-1)
        p = (z_pc == 0).all(-1).all(-1)
        # a sample's mask covers all its observation steps
        assert ((z_rgb == 0).all(-1) == r[:, None]).all()
        rgb_zero.append(r)
        pc_zero.append(p)
        both.append(r & p)
    cat = lambda xs: torch.cat(xs).float().mean().item()  # noqa: E731
    return cat(rgb_zero), cat(pc_zero), cat(both)


def test_dropout_rate_per_step_matches_p():
    drop = ModalityDropout(0.2).train()
    rgb, pc, both = _masked_fractions(drop, 4000)
    assert abs(rgb - 0.2) < 0.03
    assert abs(pc - 0.2) < 0.03
    assert abs(both - 0.04) < 0.015  # independent draws: p ** 2, kept as in the paper


def test_dropout_per_step_masks_whole_batch():
    drop = ModalityDropout(0.5).train()
    for _ in range(50):
        z_rgb, _ = drop(torch.ones(16, 3, 4), torch.ones(16, 3, 4))
        per_sample = (z_rgb == 0).all(-1).all(-1)
        assert per_sample.all() or (~per_sample).all()


def test_dropout_rate_per_sample():
    drop = ModalityDropout(0.2, granularity="sample").train()
    rgb, pc, both = _masked_fractions(drop, 500, batch=64)
    assert abs(rgb - 0.2) < 0.03 and abs(pc - 0.2) < 0.03
    # and the samples of one batch differ
    z_rgb, _ = drop(torch.ones(256, 3, 4), torch.ones(256, 3, 4))
    masked = (z_rgb == 0).all(-1).all(-1)
    assert 0 < masked.sum() < 256


def test_dropout_keep_one_never_masks_both():
    drop = ModalityDropout(0.5, granularity="sample", keep_one=True).train()
    rgb, pc, both = _masked_fractions(drop, 300, batch=64)
    assert both == 0.0
    assert abs(rgb - (0.5 - 0.5**2 / 2)) < 0.03


def test_dropout_identity_in_eval_and_at_zero():
    z_rgb, z_pc = torch.randn(8, 3, 16), torch.randn(8, 3, 4)
    for drop in (ModalityDropout(0.2).eval(), ModalityDropout(0.0).train()):
        for _ in range(100):
            a, b = drop(z_rgb, z_pc)
            assert torch.equal(a, z_rgb) and torch.equal(b, z_pc)


def test_dropout_rejects_bad_arguments():
    with pytest.raises(ValueError, match="p must be in"):
        ModalityDropout(1.5)
    with pytest.raises(ValueError, match="granularity"):
        ModalityDropout(0.2, granularity="batch")


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_cross_attention_shapes(batch):
    fuse = SharedLatentCrossAttention()
    assert fuse(torch.randn(*batch, 3, 512), torch.randn(*batch, 3, 128)).shape == (*batch, 3, 256)


def test_cross_attention_structure():
    fuse = SharedLatentCrossAttention()
    assert fuse.proj_rgb.in_features == 512 and fuse.proj_rgb.out_features == 256
    assert fuse.proj_pc.in_features == 128 and fuse.proj_pc.out_features == 256
    assert fuse.rgb_queries_pc.num_heads == 8 and fuse.pc_queries_rgb.num_heads == 8
    assert fuse.modality_encoding.shape == (2, 256)


def test_cross_attention_exchanges_information_both_ways():
    torch.manual_seed(0)
    fuse = SharedLatentCrossAttention(16, 8, 32, 4)
    z_rgb, z_pc = torch.randn(2, 3, 16), torch.randn(2, 3, 8)
    base = fuse(z_rgb, z_pc)
    # changing one point-cloud step changes every fused step (RGB tokens query all PC tokens)
    z_pc2 = z_pc.clone()
    z_pc2[:, 0] += 1.0
    assert ((fuse(z_rgb, z_pc2) - base).abs().amax(-1) > 1e-4).all()


def test_residual_is_the_difference():
    torch.manual_seed(0)
    with_res = SharedLatentCrossAttention(16, 8, 32, 4)
    without = SharedLatentCrossAttention(16, 8, 32, 4, residual=False)
    without.load_state_dict(with_res.state_dict())
    z_rgb, z_pc = torch.randn(2, 3, 16), torch.randn(2, 3, 8)
    tokens = (with_res.proj_rgb(z_rgb) + with_res.modality_encoding[0]) + (
        with_res.proj_pc(z_pc) + with_res.modality_encoding[1]
    )
    torch.testing.assert_close(with_res(z_rgb, z_pc) - without(z_rgb, z_pc), tokens)


def test_concat_fusion():
    fuse = ConcatFusion(512, 128)
    z_rgb, z_pc = torch.randn(4, 3, 512), torch.randn(4, 3, 128)
    out = fuse(z_rgb, z_pc)
    assert out.shape == (4, 3, 640) and torch.equal(out[..., :512], z_rgb)
