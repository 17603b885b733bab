import pytest
import torch

from dipole_trl.modules import PointNetEncoder, ProprioEncoder, ResNet18Encoder


def _n(module):
    return sum(p.numel() for p in module.parameters())


def test_resnet18_groupnorm_parameter_count_and_norms():
    enc = ResNet18Encoder()
    assert _n(enc) == 11_176_512
    norms = [m for m in enc.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    assert norms == []
    for m in enc.modules():
        if isinstance(m, torch.nn.GroupNorm):
            assert m.num_groups == m.num_channels // 16


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_resnet18_batch_layouts(batch):
    enc = ResNet18Encoder()
    out = enc(torch.randn(*batch, 3, 32, 32))
    assert out.shape == (*batch, 512)


@pytest.mark.parametrize("size", [32, 45, 96])
def test_resnet18_any_size_from_32(size):
    assert ResNet18Encoder()(torch.randn(1, 3, size, size)).shape == (1, 512)


def test_resnet18_rgbd_variant():
    enc = ResNet18Encoder(in_channels=4)
    assert enc(torch.randn(2, 4, 64, 64)).shape == (2, 512)
    assert _n(enc) == 11_176_512 + 64 * 7 * 7  # one more input channel in conv1


def test_resnet18_rejects_small_or_wrong_channels():
    with pytest.raises(ValueError, match=r"\[\*B, 3, H, W\] with H, W >= 32"):
        ResNet18Encoder()(torch.randn(1, 3, 16, 16))
    with pytest.raises(ValueError, match="got image shape \\[1, 4, 32, 32\\]"):
        ResNet18Encoder()(torch.randn(1, 4, 32, 32))


def test_pointnet_architecture_and_any_number_of_points():
    enc = PointNetEncoder()
    linears = [m for m in enc.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [
        (3, 64),
        (64, 128),
        (128, 256),
        (256, 128),
    ]
    assert sum(isinstance(m, torch.nn.LayerNorm) for m in enc.modules()) == 4
    for n in (1, 17, 4096):
        assert enc(torch.randn(2, 3, n, 3)).shape == (2, 3, 128)


def test_pointnet_is_permutation_invariant():
    enc = PointNetEncoder()
    pts = torch.randn(2, 100, 3)
    perm = torch.randperm(100)
    torch.testing.assert_close(enc(pts), enc(pts[:, perm]))


def test_pointnet_rejects_bad_shape():
    with pytest.raises(ValueError, match=r"expected \[\*B, N, 3\]"):
        PointNetEncoder()(torch.randn(2, 10, 4))
    with pytest.raises(ValueError, match="N >= 1"):
        PointNetEncoder()(torch.randn(2, 0, 3))


def test_proprio_encoder():
    enc = ProprioEncoder(9)
    assert enc(torch.randn(2, 3, 9)).shape == (2, 3, 64)
    with pytest.raises(ValueError, match=r"expected \[\*B, 9\]"):
        enc(torch.randn(2, 7))
