"""Tests of the issue-13 baselines: depth input, RGB-D encoders, MultiMAE pretraining, SpUNet.

Training checks run on real benchmark data: two scripted ``close_box`` L1 demonstrations
at 32 px / 64 points, generated once per module by the library's own generator.
"""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from dipole_trl import DiffusionLoss, keys, make_policy
from dipole_trl.data import load_demonstrations
from dipole_trl.data.generate import generate
from dipole_trl.modules.baselines import pretrained_from
from dipole_trl.modules.depth import DepthNormalizer, normalize_depth
from dipole_trl.modules.encoders import ResNet18Encoder
from dipole_trl.modules.multimae import MultiMAEEncoder, MultiMAEPretrainer, patchify
from dipole_trl.modules.vit import RGBDViTEncoder
from dipole_trl.policy import count_parameters
from dipole_trl.pretrain.multimae import load_pretrained_encoder, pretrain_multimae

IMAGE, POINTS, TO, HORIZON = 32, 64, 2, 8
BASELINE_NAMES = ("rgbd_resnet18", "rgbd_vit", "rgbd_multimae", "pc_ponderv2")
SMOKE = dict(
    image_size=IMAGE,
    num_points=POINTS,
    n_obs_steps=TO,
    horizon=HORIZON,
    n_action_steps=4,
    down_dims=(32, 64, 128),
    num_inference_steps=4,
    sampler="ddim",
)
# the CPU sizes of the baselines' own encoders (only those models have the option)
SIZES = {
    "rgbd_vit": dict(vit_config="cpu"),
    "rgbd_multimae": dict(vit_config="cpu"),
    "pc_ponderv2": dict(spunet_config="cpu"),
}


def _make(name: str, **overrides):
    return make_policy(
        name, action_dim=9, proprio_dim=9, **{**SMOKE, **SIZES.get(name, {}), **overrides}
    )


def _encoder_of(policy):
    enc = policy.obs_encoder
    return enc.rgb_encoder if enc.rgb_encoder is not None else enc.point_encoder


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("baselines") / "close_box_L1"
    generate("close_box", "L1", 2, root, image_size=IMAGE, num_points=POINTS, progress=False)
    return root


@pytest.fixture(scope="module")
def batch(demos):
    buffer = load_demonstrations(
        demos, horizon=HORIZON, n_obs_steps=TO, n_action_steps=4, batch_size=8, seed=42
    )
    return buffer.normalizer_stats(), buffer.sample()


# ----------------------------------------------------------------------------- depth
def test_normalize_depth_maps_invalid_pixels_and_range():
    nan, inf = float("nan"), float("inf")
    depth = torch.tensor([[0.0, -0.2, nan, inf], [-inf, 0.75, 3.0, 7.5]])
    out = normalize_depth(depth, max_depth=3.0)
    expected = torch.tensor([[1.0, 1.0, 1.0, 1.0], [1.0, -0.5, 1.0, 1.0]])
    torch.testing.assert_close(out, expected)
    out = normalize_depth(depth, max_depth=1.5, invalid_value=-1.0)
    torch.testing.assert_close(out, torch.tensor([[-1.0, -1.0, -1.0, -1.0], [-1.0, 0.0, 1.0, 1.0]]))
    assert out.dtype == torch.float32 and torch.isfinite(out).all()
    big = torch.rand(2, 3, 16, 16, dtype=torch.float64) * 4
    big[0, 0, :4] = nan
    out = DepthNormalizer()(big)
    assert (
        out.shape == big.shape and out.min() >= -1 and out.max() <= 1 and torch.isfinite(out).all()
    )


def test_normalize_depth_rejects_bad_arguments():
    with pytest.raises(ValueError, match="max_depth"):
        normalize_depth(torch.ones(2), max_depth=0.0)
    with pytest.raises(ValueError, match="invalid_value"):
        DepthNormalizer(invalid_value=2.0)
    with pytest.raises(TypeError, match="metres"):
        normalize_depth(torch.ones(2, dtype=torch.int64))


def test_rgbd_policy_never_feeds_nan(batch):
    stats, sample = batch
    policy = _make("rgbd_resnet18")
    policy.set_normalization(stats)
    td = sample.clone()
    depth = td.get(keys.DEPTH_KEY)
    depth[..., :5, :] = float("nan")
    depth[..., 5:8, :] = float("inf")
    depth[..., 8:10, :] = 0.0
    seen = {}
    policy.obs_encoder.rgb_encoder.register_forward_pre_hook(
        lambda m, a: seen.setdefault("x", a[0])
    )
    cond = policy.encode(td)
    assert seen["x"].shape[-3] == 4 and torch.isfinite(seen["x"]).all()
    assert (seen["x"][..., 3, :10, :] == 1.0).all()  # invalid pixels -> the far end, +1
    assert torch.isfinite(cond).all()


def test_rgbd_policy_requires_depth(batch):
    _, sample = batch
    policy = _make("rgbd_vit")
    assert keys.DEPTH_KEY in policy.in_keys
    with pytest.raises(KeyError, match="depth"):
        policy.encode(sample.exclude(keys.DEPTH_KEY))
    bad = sample.clone()
    bad.set(keys.DEPTH_KEY, torch.zeros(8, TO, IMAGE // 2, IMAGE // 2))
    with pytest.raises(ValueError, match="depth"):
        policy.encode(bad)


# -------------------------------------------------------------------- parameter counts
def _vit_count(channels, patch, dim, depth, tokens):
    block = (
        2 * 2 * dim
        + (dim * 3 * dim + 3 * dim)
        + (dim * dim + dim)
        + (dim * 4 * dim + 4 * dim)
        + (4 * dim * dim + dim)
    )
    embed = channels * patch * patch * dim + dim
    return embed + dim + (tokens + 1) * dim + depth * block + 2 * dim  # + cls, pos, final norm


def test_paper_scale_parameter_counts():
    # ResNet-18 (GroupNorm, no fc) is 11,176,512 on 3 channels; a 4th input channel adds 64 x 7 x 7.
    assert count_parameters(ResNet18Encoder(in_channels=4)) == 11_176_512 + 64 * 49 == 11_179_648
    assert count_parameters(RGBDViTEncoder(224)) == _vit_count(4, 16, 768, 12, 196) == 85_995_264
    assert count_parameters(RGBDViTEncoder(256)) == _vit_count(4, 16, 768, 12, 256) == 86_041_344
    # MultiMAE: two adapters (3 and 1 channels), modality embeddings, a global token, fixed
    # sin-cos positions (no parameters), the same 12 blocks and final norm.
    d = 768
    # = a 4-channel ViT without learned positions (tokens=-1), its CLS the global token,
    # plus the second adapter's bias and the two modality embeddings
    multimae = _vit_count(4, 16, d, 12, -1) + d + 2 * d
    assert count_parameters(MultiMAEEncoder(256)) == multimae == 85_846_272
    assert count_parameters(MultiMAEEncoder(224)) == 85_846_272


def test_small_config_parameter_counts():
    assert (
        count_parameters(RGBDViTEncoder(32, config="cpu"))
        == _vit_count(4, 8, 192, 4, 16)
        == 1_832_640
    )
    assert count_parameters(RGBDViTEncoder(64, config="cpu")) == 1_841_856
    assert count_parameters(MultiMAEEncoder(64, config="cpu")) == 1_829_952


def test_spunet_parameter_counts():
    pytest.importorskip("spconv")
    from dipole_trl.modules.spunet import SpUNetEncoder

    assert count_parameters(SpUNetEncoder()) == 39_156_576
    assert count_parameters(SpUNetEncoder(in_channels=6)) == 39_156_576 + 3 * 125 * 32
    assert (
        count_parameters(SpUNetEncoder(channels=(16, 32, 64, 64, 64, 32, 32, 32), layers=(1,) * 8))
        == 1_211_440
    )


# ------------------------------------------------------------- training on real data
# Minutes each on 2 cores for the three larger encoders: those run in the slow step of CI.
@pytest.mark.parametrize(
    "name",
    [n if n == "rgbd_vit" else pytest.param(n, marks=pytest.mark.slow) for n in BASELINE_NAMES],
)
def test_baseline_trains_on_benchmark_data(name, batch):
    if name == "pc_ponderv2":
        pytest.importorskip("spconv")
    stats, sample = batch
    policy = _make(name)
    policy.set_normalization(stats)
    # every baseline shares DIPOLE's proprio MLP and head: only the observation encoder differs
    dipole = _make("dipole")
    assert count_parameters(policy.obs_encoder.proprio_encoder) == count_parameters(
        dipole.obs_encoder.proprio_encoder
    )
    assert [type(m) for m in policy.unet.modules()] == [type(m) for m in dipole.unet.modules()]
    loss_fn = DiffusionLoss(policy)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    encoder = _encoder_of(policy)
    losses = []
    for step in range(30):
        torch.manual_seed(0)  # the same noise and timesteps each step: a fixed objective
        loss = loss_fn(sample.clone())["loss_diffusion"]
        optimizer.zero_grad()
        loss.backward()
        if step == 0:
            grads = [p.grad for p in encoder.parameters() if p.grad is not None]
            assert grads, f"{name}: no gradient reached the observation encoder"
            assert float(torch.stack([g.norm() for g in grads]).norm()) > 0
        optimizer.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0], f"{name}: loss {losses[0]:.3f} -> {losses[-1]:.3f}"
    out = policy.eval()(sample.exclude(keys.ACTION_KEY, keys.ACTION_PAD_KEY))
    assert out[keys.ACTION_PRED_KEY].shape == (8, HORIZON, 9)
    assert out[keys.ACTION_CHUNK_KEY].shape == (8, 4, 9)
    assert torch.isfinite(out[keys.ACTION_CHUNK_KEY]).all()
    policy.obs_encoder.masked_modality = "both"  # masking the visual feature changes the condition
    masked = policy.encode(sample)
    policy.obs_encoder.masked_modality = "none"
    assert not torch.allclose(masked, policy.encode(sample))


def test_unknown_baseline_and_config_are_refused():
    with pytest.raises(ValueError, match="model: got 'rgbd_swin', expected one of.*'rgbd_vit'"):
        make_policy("rgbd_swin", action_dim=9, proprio_dim=9, image_size=32)
    with pytest.raises(ValueError, match="spunet_config: got 'huge', expected one of"):
        make_policy("pc_ponderv2", action_dim=9, proprio_dim=9, spunet_config="huge")
    with pytest.raises(ValueError, match="patch size"):
        RGBDViTEncoder(36, config="cpu")
    with pytest.raises(ValueError, match="unknown config"):
        MultiMAEEncoder(32, config="huge")
    with pytest.raises(ValueError, match=r"\[\*B, 4, 32, 32\]"):
        MultiMAEEncoder(32, config="cpu")(torch.zeros(2, 3, 32, 32))


# ------------------------------------------------------------------------- MultiMAE
def test_multimae_masking_budget_and_dirichlet_shares():
    pre = MultiMAEPretrainer(MultiMAEEncoder(64, config="cpu"), decoder_dim=32, decoder_depth=1)
    n = pre.encoder.num_patches
    assert pre.num_visible == round(0.25 * 2 * n) == 32
    visible = pre.sample_visible(2000)
    assert visible.shape == (2000, 2, n)
    assert (visible.sum((1, 2)) == pre.num_visible).all()
    share = visible[:, 0].sum(-1).float() / pre.num_visible
    # Dirichlet(1, 1) over two modalities: the RGB share is uniform on [0, 1]
    assert abs(share.mean().item() - 0.5) < 0.03
    assert abs(share.var().item() - 1 / 12) < 0.01
    assert (share < 0.1).any() and (share > 0.9).any()


def test_multimae_loss_counts_masked_patches_only():
    torch.manual_seed(0)
    enc = MultiMAEEncoder(32, config="cpu")
    pre = MultiMAEPretrainer(enc, decoder_dim=32, decoder_depth=1)
    rgb, depth = torch.rand(3, 3, 32, 32) * 2 - 1, torch.rand(3, 1, 32, 32) * 2 - 1
    torch.manual_seed(1)
    base = pre(rgb, depth)
    torch.manual_seed(1)
    visible = pre.sample_visible(3)
    # change the pixels of one visible RGB patch only: the encoder sees it, the loss target does not
    b, idx = torch.nonzero(visible[:, 0])[0].tolist()
    target = patchify(rgb, 8)
    assert target.shape == (3, 16, 192)
    rgb2 = rgb.clone()
    r, c = divmod(idx, 4)
    rgb2[b, :, r * 8 : (r + 1) * 8, c * 8 : (c + 1) * 8] = 5.0
    pre.decoders["rgb"].head.weight.data.zero_()
    pre.decoders[
        "rgb"
    ].head.bias.data.zero_()  # predictions 0: loss = mean square of masked targets
    torch.manual_seed(1)
    out = pre(rgb2, depth)
    masked = ~visible[:, 0]
    expected = ((target**2).mean(-1) * masked).sum() / masked.sum()
    torch.testing.assert_close(out["loss_rgb"], expected)
    assert torch.isfinite(base["loss"])


def test_multimae_pretraining_loss_falls_and_checkpoint_loads(demos, batch, tmp_path):
    ckpt = tmp_path / "mm" / "encoder.pt"
    summary = pretrain_multimae(
        demos,
        out=ckpt,
        steps=40,
        batch_size=16,
        lr=1e-3,
        config="cpu",
        decoder_dim=64,
        decoder_depth=1,
        log_every=0,
    )
    losses = summary["losses"]
    first, last = sum(losses[:5]) / 5, sum(losses[-5:]) / 5
    assert last < 0.6 * first, f"reconstruction loss {first:.3f} -> {last:.3f}"
    assert ckpt.is_file() and not list(ckpt.parent.glob("*.tmp"))
    assert summary["task"] == "close_box" and summary["benchmark_version"] is not None

    stats, sample = batch
    policy = _make("rgbd_multimae")
    policy.set_normalization(stats)
    encoder = policy.obs_encoder.rgb_encoder
    assert encoder.pretrained_from is None  # from scratch until loaded
    before = policy.encode(sample)
    assert pretrained_from(policy) is None
    load_pretrained_encoder(policy, ckpt)
    assert encoder.pretrained_from == str(ckpt) and pretrained_from(policy) == str(ckpt)
    after = policy.encode(sample)
    assert not torch.allclose(before, after)
    # the label travels with the policy's weights
    rebuilt = _make("rgbd_multimae")
    rebuilt.load_state_dict(policy.state_dict())
    assert rebuilt.obs_encoder.rgb_encoder.pretrained_from == str(ckpt)
    rebuilt.set_normalization(stats)
    torch.testing.assert_close(rebuilt.encode(sample), after)

    with pytest.raises(ValueError, match="image_size"):
        load_pretrained_encoder(_make("rgbd_multimae", image_size=64), ckpt)
    with pytest.raises(ValueError, match="max_depth"):
        load_pretrained_encoder(_make("rgbd_multimae", max_depth=2.0), ckpt)
    with pytest.raises(TypeError, match="MultiMAE"):
        load_pretrained_encoder(_make("rgbd_vit"), ckpt)
    bad = tmp_path / "bad.pt"
    torch.save({"format": "something else"}, bad)
    with pytest.raises(ValueError, match="format"):
        load_pretrained_encoder(encoder, bad)


def test_multimae_pretrain_command(demos, tmp_path):
    out = tmp_path / "cli.pt"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dipole_trl.pretrain.multimae",
            str(demos),
            "--out",
            str(out),
            "--steps",
            "2",
            "--batch-size",
            "4",
            "--config",
            "cpu",
            "--decoder-dim",
            "32",
            "--decoder-depth",
            "1",
            "--threads",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert out.is_file()
    state = torch.load(out, weights_only=True)
    assert state["format"] == "dipole_trl.multimae_encoder"
    assert state["encoder_config"] == {"config": "cpu", "image_size": IMAGE, "max_depth": 3.0}
    assert state["pretraining"]["steps"] == 2


# --------------------------------------------------------------------------- SpUNet
def test_spunet_gradients_match_finite_differences():
    pytest.importorskip("spconv")
    from dipole_trl.modules.spunet import SpUNetEncoder

    # one thread: spconv's CPU kernels sum in a thread-dependent order, and the finite
    # difference of a 1e-6 step must see one function
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    enc = SpUNetEncoder(channels=(8,) * 8, layers=(1,) * 8).double()
    points = torch.rand(2, 64, 3, dtype=torch.float64) * 0.1
    weight = torch.randn(128, dtype=torch.float64)

    def f():
        return (enc(points) * weight).sum()

    f().backward()
    for param in (enc.stem[0].weight, enc.down[2][0].weight, enc.up[1][0].weight):
        i = int(param.grad.flatten().abs().argmax())
        with torch.no_grad():
            param.view(-1)[i] += 1e-6
            a = f()
            param.view(-1)[i] -= 2e-6
            b = f()
            param.view(-1)[i] += 1e-6
        assert abs(float(param.grad.flatten()[i]) - float((a - b) / 2e-6)) < 1e-4 * max(
            1.0, abs(float(param.grad.flatten()[i]))
        )
    torch.set_num_threads(threads)


def test_spunet_voxels_are_metric():
    pytest.importorskip("spconv")
    from dipole_trl.modules.spunet import voxelize

    pts = torch.tensor([[[0.0, 0.0, 0.0], [0.004, 0.001, 0.0], [0.006, 0.0, 0.0], [0.1, 0.1, 0.1]]])
    feats, idx, shape = voxelize(pts, 0.005)
    assert idx.shape == (3, 4)  # the first two points share one 5 mm voxel
    assert shape == [32, 32, 32] and all(s % 16 == 0 for s in shape)
    torch.testing.assert_close(feats[0], torch.tensor([0.002, 0.0005, 0.0]))
    policy = _make("pc_ponderv2")
    assert (
        policy.obs_encoder.point_encoder.metric_input
        and policy.obs_encoder.point_encoder.pretrained_from is None
    )


def test_ponderv2_without_spconv_names_the_extra():
    code = (
        "import sys; sys.modules['spconv'] = None; sys.modules['spconv.pytorch'] = None\n"
        "from dipole_trl import make_policy\n"
        "make_policy('rgbd_resnet18', action_dim=9, proprio_dim=9, image_size=32)\n"  # unaffected
        "try:\n"
        "    make_policy('pc_ponderv2', action_dim=9, proprio_dim=9)\n"
        "except ImportError as e:\n"
        "    print('IMPORT-ERROR', e)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "IMPORT-ERROR" in proc.stdout and 'pip install "dipole_trl[ponderv2]"' in proc.stdout


def test_policy_checkpoint_keeps_the_pretraining_label(demos, batch, tmp_path):
    from dipole_trl import EMA
    from dipole_trl.checkpoint import load_policy, save_checkpoint

    stats, sample = batch
    ckpt = tmp_path / "encoder.pt"
    pretrain_multimae(
        demos,
        out=ckpt,
        steps=2,
        batch_size=4,
        config="cpu",
        decoder_dim=32,
        decoder_depth=1,
        log_every=0,
    )
    policy = _make("rgbd_multimae")
    policy.set_normalization(stats)
    load_pretrained_encoder(policy, ckpt)
    ema = EMA(policy)  # after loading: the EMA copy starts from the pretrained weights
    path = save_checkpoint(
        tmp_path / "policy.pt",
        {
            "policy": policy.config.to_dict(),
            "model": policy.state_dict(),
            "ema": ema.state_dict(),
        },
    )
    loaded = load_policy(path)
    assert loaded.obs_encoder.rgb_encoder.pretrained_from == str(ckpt)
    torch.testing.assert_close(loaded.encode(sample), ema.module.encode(sample))
    scratch = load_policy(
        save_checkpoint(
            tmp_path / "scratch.pt",
            {
                "policy": policy.config.to_dict(),
                "model": _make("rgbd_multimae").state_dict(),
            },
        )
    )
    assert scratch.obs_encoder.rgb_encoder.pretrained_from is None


def test_early_fusion_trains_on_benchmark_data_and_evaluates(demos):
    """``dipole_early_fusion`` reads the per-point colour the env and the demonstrations carry."""
    from dipole_trl.data import DemonstrationBuffer
    from dipole_trl.evaluation import EvalCase, run_suite

    policy = _make("dipole_early_fusion")
    buffer = DemonstrationBuffer.for_policy(demos, policy.config, batch_size=8, seed=42)
    sample = buffer.sample()
    colours = sample[keys.POINT_COLOR_KEY]
    assert colours.shape == (8, TO, POINTS, 3) and colours.std() > 0.01
    assert keys.DEPTH_KEY not in sample.keys(True)  # only what the policy reads
    policy.set_normalization(buffer.normalizer_stats())
    loss_fn = DiffusionLoss(policy)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    encoder = policy.obs_encoder.point_encoder
    losses = []
    for step in range(20):
        torch.manual_seed(0)  # the same noise and timesteps each step: a fixed objective
        loss = loss_fn(sample.clone())["loss_diffusion"]
        optimizer.zero_grad()
        loss.backward()
        if step == 0:
            grads = [p.grad.norm() for p in encoder.parameters() if p.grad is not None]
            assert grads and float(torch.stack(grads).norm()) > 0
        optimizer.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0], f"loss {losses[0]:.3f} -> {losses[-1]:.3f}"
    policy.eval()
    # the colours reach the condition: other colours, another condition
    grey = sample.clone().set(keys.POINT_COLOR_KEY, torch.full_like(colours, 0.5))
    assert not torch.allclose(policy.encode(sample), policy.encode(grey))
    policy.obs_encoder.masked_modality = "point_cloud"
    masked = policy.encode(sample)
    policy.obs_encoder.masked_modality = "none"
    assert not torch.allclose(masked, policy.encode(sample))
    cases = [
        EvalCase("close_box", "L1", "iid", trials=2),
        EvalCase("close_box", "L1", "ood", masked="point_cloud", trials=2),
    ]
    rows = run_suite(policy, cases, num_envs=2, max_steps=8, progress=False)
    assert [(r["split"], r["masked"], r["trials"]) for r in rows] == [
        ("iid", None, 2),  # an unmasked row records no masking
        ("ood", "point_cloud", 2),
    ]
    assert all(r["mean_episode_length"] == 8 and r["model"] == "dipole_early_fusion" for r in rows)


@pytest.mark.parametrize("name", ["rgbd_multimae", "pc_ponderv2"])
def test_baseline_runs_closed_loop_in_the_benchmark(name, batch):
    # the env's depth (and metric points) reach the encoder through the evaluation history
    if name == "pc_ponderv2":
        pytest.importorskip("spconv")
    from dipole_trl.evaluation import evaluate

    stats, _ = batch
    policy = _make(name)
    policy.set_normalization(stats)
    result = evaluate(
        policy,
        task="close_box",
        level="L1",
        num_trials=2,
        num_envs=2,
        progress=False,
        max_steps=8,
        image_size=IMAGE,
        num_points=POINTS,
    )
    assert result["trials"] == 2 and result["mean_episode_length"] == 8
    assert 0 <= result["successes"] <= 2


@pytest.mark.parametrize(
    "module",
    [
        "modules.depth",
        "modules.vit",
        "modules.multimae",
        "modules.spunet",
        "modules.ponder",
        "modules.baselines",
        "modules.condition",
        "experiments.tables",
        "experiments.results",
    ],
)
def test_docstring_examples_run(module):
    import doctest
    import importlib

    if module == "modules.spunet":
        pytest.importorskip("spconv")
    mod = importlib.import_module(f"dipole_trl.{module}")
    failed, attempted = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert attempted > 0 and failed == 0


def test_config_fields_of_the_baselines():
    from dipole_trl.configs.policy import ConfigError, PolicyConfig

    vit = PolicyConfig.for_model("rgbd_vit")
    assert (vit.encoder.vit_config, vit.encoder.max_depth) == ("base", 3.0)
    assert "rgb_in_channels" not in vit.to_dict()
    assert vit.observation_keys == (keys.RGB_KEY, keys.DEPTH_KEY, keys.PROPRIO_KEY)
    assert PolicyConfig.from_dict(vit.to_dict()) == vit
    pc = PolicyConfig.for_model("pc_ponderv2")
    assert (pc.encoder.spunet_config, pc.encoder.voxel_size, pc.encoder.point_feature_dim) == (
        "ponderv2", 0.005, 128
    )
    assert pc.observation_keys == (keys.POINT_CLOUD_KEY, keys.PROPRIO_KEY)
    with pytest.raises(
        ConfigError, match="vit_config: got 'cpu', but the 'dipole' model has no such option"
    ):
        PolicyConfig.for_model("dipole", vit_config="cpu")
    with pytest.raises(ConfigError, match="voxel_size"):
        PolicyConfig.for_model("rgbd_resnet18", voxel_size=0.01)
    with pytest.raises(ConfigError, match="vit_config: got 'huge'"):
        PolicyConfig.for_model("rgbd_multimae", vit_config="huge")
    with pytest.raises(ConfigError, match="max_depth"):
        PolicyConfig.for_model("rgbd_resnet18", max_depth=-1.0)
