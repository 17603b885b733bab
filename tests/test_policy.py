import numpy as np
import pytest
import torch
from _policy_utils import ACTION_DIM, PROPRIO_DIM, make_obs, make_small_policy
from tensordict import TensorDict
from torchrl.modules import MultiStepActorWrapper

from dipole_trl import MODEL_NAMES, DiffusionLoss, keys, make_policy
from dipole_trl.configs.policy import ConfigError

UNET_BASE, UNET_PER_COND = 62_993_545, 14_336
# per-step condition size of each variant at the paper's settings (To = 3)
STEP_DIM = {
    "dipole": 256 + 64,
    "dipole_no_dropout": 256 + 64,
    "dipole_no_residual": 256 + 64,
    "dipole_concat": 512 + 128 + 64,
    "dipole_early_fusion": 128 + 64,
    "rgb_resnet18": 512 + 64,
    "pc_dp3": 64 + 64,
    "rgbd_resnet18": 512 + 64,
    "rgbd_vit": 768 + 64,  # ViT-B/16 CLS token
    "rgbd_multimae": 768 + 64,
    "pc_ponderv2": 128 + 64,
}


def _n(module):
    return sum(p.numel() for p in module.parameters())


def test_paper_defaults():
    policy = make_policy("dipole", action_dim=9, proprio_dim=9)
    assert (policy.n_obs_steps, policy.horizon, policy.n_action_steps) == (3, 8, 4)
    assert (policy.image_size, policy.num_points) == (256, 4096)
    assert (policy.sampler, policy.num_inference_steps) == ("ddpm", 100)
    assert policy.obs_encoder.dropout.p == 0.2 and policy.obs_encoder.dropout.granularity == "step"
    assert policy.global_cond_dim == 960
    assert _n(policy.unet) == UNET_BASE + UNET_PER_COND * 960 == 76_756_105
    assert _n(policy.obs_encoder.rgb_encoder) == 11_176_512
    assert policy.obs_encoder.point_encoder.out_dim == 128
    assert policy.scheduler.num_train_timesteps == 100


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_variant_unet_size_at_paper_settings(name):
    policy = make_policy(name, action_dim=9, proprio_dim=9)
    assert policy.global_cond_dim == 3 * STEP_DIM[name]
    assert _n(policy.unet) == UNET_BASE + UNET_PER_COND * 3 * STEP_DIM[name]


def test_variants_differ_as_named():
    enc = {n: make_small_policy(n).obs_encoder for n in MODEL_NAMES}
    assert enc["dipole_no_dropout"].dropout.p == 0.0
    assert (
        enc["dipole_no_residual"].fusion.residual is False and enc["dipole"].fusion.residual is True
    )
    assert (
        type(enc["dipole_concat"].fusion).__name__ == "ConcatFusion"
        and enc["dipole_concat"].dropout.p == 0.2
    )
    assert (
        enc["dipole_early_fusion"].rgb_encoder is None
        and enc["dipole_early_fusion"].point_encoder.in_channels == 6
    )
    assert enc["rgb_resnet18"].point_encoder is None and enc["pc_dp3"].rgb_encoder is None


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_in_and_out_keys(name):
    policy = make_small_policy(name)
    expected = {
        "dipole_early_fusion": [keys.POINT_CLOUD_KEY, keys.POINT_COLOR_KEY, keys.PROPRIO_KEY],
        "rgb_resnet18": [keys.RGB_KEY, keys.PROPRIO_KEY],
        "pc_dp3": [keys.POINT_CLOUD_KEY, keys.PROPRIO_KEY],
        "pc_ponderv2": [keys.POINT_CLOUD_KEY, keys.PROPRIO_KEY],
        **{
            n: [keys.RGB_KEY, keys.DEPTH_KEY, keys.PROPRIO_KEY]
            for n in ("rgbd_resnet18", "rgbd_vit", "rgbd_multimae")
        },
    }.get(name, [keys.RGB_KEY, keys.POINT_CLOUD_KEY, keys.PROPRIO_KEY])
    assert policy.in_keys == expected
    assert policy.out_keys == [keys.ACTION_PRED_KEY, keys.ACTION_CHUNK_KEY]
    out = policy.eval()(make_obs((2,)))
    assert out[keys.ACTION_PRED_KEY].shape == (2, 8, ACTION_DIM)


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_batch_layouts(batch):
    policy = make_small_policy().eval()
    out = policy(make_obs(batch))
    pred, chunk = out[keys.ACTION_PRED_KEY], out[keys.ACTION_CHUNK_KEY]
    assert pred.shape == (*batch, 8, ACTION_DIM) and pred.dtype == torch.float32
    assert chunk.shape == (*batch, 4, ACTION_DIM)
    torch.testing.assert_close(chunk, pred[..., 2:6, :])  # from index n_obs_steps - 1


def test_custom_keys():
    policy = make_small_policy(
        "pc_dp3", point_cloud_key=("obs", "pts"), proprio_key="q", action_chunk_key="act_chunk"
    )
    obs = make_obs((2,))
    td = TensorDict({("obs", "pts"): obs[keys.POINT_CLOUD_KEY], "q": obs[keys.PROPRIO_KEY]}, [2])
    assert policy.eval()(td)["act_chunk"].shape == (2, 4, ACTION_DIM)


def test_same_seed_same_output_and_real_sampling():
    policy = make_small_policy().eval()
    obs = make_obs((2,))
    torch.manual_seed(7)
    a = policy(obs.clone())[keys.ACTION_PRED_KEY]
    torch.manual_seed(7)
    b = policy(obs.clone())[keys.ACTION_PRED_KEY]
    c = policy(obs.clone())[keys.ACTION_PRED_KEY]
    assert torch.equal(a, b)
    assert not torch.equal(a, c)  # every call is a fresh sample from noise


def test_ddim_on_the_same_weights_and_denormalization():
    policy = make_small_policy().eval()
    low, high = torch.linspace(10, 18, ACTION_DIM), torch.linspace(11, 30, ACTION_DIM)
    policy.set_normalization(
        {
            keys.ACTION_KEY: {"min": low, "max": high},
            keys.PROPRIO_KEY: {"min": -torch.ones(PROPRIO_DIM), "max": torch.ones(PROPRIO_DIM)},
        }
    )
    for sampler, steps in (("ddpm", 8), ("ddim", 4)):
        policy.set_sampler(sampler, steps)
        assert (policy.config.sampler, policy.num_inference_steps) == (sampler, steps)
        pred = policy(make_obs((16,)))[keys.ACTION_PRED_KEY]
        assert (pred >= low - 1e-4).all() and (pred <= high + 1e-4).all()
        # and the output spans the range: de-normalization really applied per channel
        assert (pred.amax((0, 1)) - pred.amin((0, 1)) > 0.2 * (high - low)).all()


def test_normalization_round_trip_and_travels_in_state_dict():
    policy = make_small_policy()
    stats = {
        "action": {"min": torch.arange(9.0), "max": torch.arange(9.0) * 2 + 1},
        ("observation", "proprio"): {"min": torch.zeros(9), "max": torch.full((9,), 4.0)},
        keys.POINT_CLOUD_KEY: {
            "min": torch.tensor([-1.0, -1.0, 0.0]),
            "max": torch.tensor([1.0, 1.0, 0.0]),
        },
    }
    policy.set_normalization(stats)
    a = torch.rand(5, 8, 9) * 10
    torch.testing.assert_close(policy.unnormalize_action(policy.normalize_action(a)), a)
    torch.testing.assert_close(policy.normalize_action(torch.arange(9.0)), -torch.ones(9))
    torch.testing.assert_close(
        policy.point_normalizer.normalize(torch.tensor([1.0, -1.0, 0.0])),
        torch.tensor([1.0, -1.0, 0.0]),
    )
    fresh = make_small_policy()
    fresh.load_state_dict(policy.state_dict())
    torch.testing.assert_close(fresh.normalize_action(a), policy.normalize_action(a))
    with pytest.raises(KeyError, match="missing statistics for key 'action'"):
        fresh.set_normalization({keys.PROPRIO_KEY: stats[("observation", "proprio")]})


def test_any_number_of_points_is_accepted():
    """PointNet pools over the points: the cloud size is a data choice, not the network's."""
    policy = make_small_policy().eval()
    for n in (16, 200):
        out = policy(make_obs((2,), num_points=n))
        assert out[keys.ACTION_PRED_KEY].isfinite().all()


@pytest.mark.parametrize(
    "mutate,error,pattern",
    [
        (lambda td: td.del_(keys.RGB_KEY), KeyError, r"missing key \('observation', 'rgb'\)"),
        (
            lambda td: td.set(keys.RGB_KEY, td[keys.RGB_KEY].float()),
            TypeError,
            r"'rgb'\): got dtype torch.float32, expected torch.uint8",
        ),
        (
            lambda td: td.set(keys.PROPRIO_KEY, torch.randn(2, 3, 5)),
            ValueError,
            r"'proprio'\): got shape \[2, 3, 5\], expected \[2, 3, 9\]",
        ),
        (
            lambda td: td.set(keys.POINT_CLOUD_KEY, torch.randn(2, 3, 32, 2)),
            ValueError,
            r"'point_cloud'\): got shape \[2, 3, 32, 2\], expected \[2, 3, \*, 3\].*N, 3",
        ),
        (
            lambda td: td.set(keys.POINT_CLOUD_KEY, torch.randint(0, 5, (2, 3, 64, 3))),
            TypeError,
            "expected a floating dtype",
        ),
    ],
)
def test_bad_inputs_name_the_key(mutate, error, pattern):
    policy = make_small_policy().eval()
    td = make_obs((2,))
    mutate(td)
    with pytest.raises(error, match=pattern):
        policy(td)


def test_wrong_history_length_is_named():
    policy = make_small_policy().eval()
    with pytest.raises(
        ValueError,
        match=r"'rgb'\): got shape \[2, 2, 3, 32, 32\], expected \[2, 3, 3, 32, 32\].*To=3",
    ):
        policy(make_obs((2,), n_obs_steps=2))
    loss = DiffusionLoss(make_small_policy())
    with pytest.raises(
        ValueError, match=r"key 'action': got shape \[2, 4, 9\], expected \[2, 8, 9\]"
    ):
        loss(make_obs((2,), horizon=4))


def test_bad_construction():
    with pytest.raises(
        ConfigError, match="model: got 'dp4', expected one of \\['dipole', 'rgb_resnet18'"
    ):
        make_policy("dp4", action_dim=9, proprio_dim=9)
    with pytest.raises(ConfigError, match=r"unknown PolicyConfig fields \['image_sise'\]"):
        make_policy("dipole", action_dim=9, proprio_dim=9, image_sise=32)
    with pytest.raises(ConfigError, match="horizon: got 6, expected a multiple of 4"):
        make_small_policy(horizon=6, n_action_steps=2)
    with pytest.raises(ConfigError, match="n_obs_steps - 1 \\+ n_action_steps <= horizon"):
        make_small_policy(n_action_steps=7)


def _encoder_grad_norms(policy, masked):
    policy.train()
    policy.zero_grad()
    with policy.masked(masked):
        DiffusionLoss(policy)(make_obs((4,)))["loss_diffusion"].backward()
    norm = lambda m: sum(float(p.grad.abs().sum()) for p in m.parameters() if p.grad is not None)  # noqa: E731
    enc = policy.obs_encoder
    return norm(enc.rgb_encoder), norm(enc.point_encoder), norm(enc.proprio_encoder)


def test_masked_modality_gets_no_gradient():
    policy = make_small_policy("dipole", dropout_p=0.0)
    rgb, pc, q = _encoder_grad_norms(policy, "none")
    assert rgb > 0 and pc > 0 and q > 0
    rgb, pc, q = _encoder_grad_norms(policy, "rgb")
    assert rgb == 0.0 and pc > 0 and q > 0
    rgb, pc, q = _encoder_grad_norms(policy, "point_cloud")
    assert pc == 0.0 and rgb > 0 and q > 0


def test_modality_dropout_starves_the_masked_encoder_per_step():
    # with p = 0.5 over many steps, some steps train only the point cloud, some only RGB
    policy = make_small_policy("dipole", dropout_p=0.5)
    seen = set()
    for seed in range(12):
        torch.manual_seed(seed)
        rgb, pc, _ = _encoder_grad_norms(policy, "none")
        seen.add((rgb > 0, pc > 0))
    assert (False, True) in seen and (True, False) in seen and (True, True) in seen


def test_masked_modality_in_eval_ignores_that_input():
    policy = make_small_policy().eval()
    obs = make_obs((2,))
    other = obs.clone()
    other[keys.RGB_KEY] = 255 - other[keys.RGB_KEY]
    with policy.masked("rgb"):
        torch.manual_seed(0)
        a = policy(obs)[keys.ACTION_PRED_KEY]
        torch.manual_seed(0)
        b = policy(other)[keys.ACTION_PRED_KEY]
    assert torch.equal(a, b)
    torch.manual_seed(0)  # outside the block the RGB input matters again
    c = policy(other)[keys.ACTION_PRED_KEY]
    assert not torch.equal(a, c) and policy.masked_modality == "none"


def test_masked_refuses_a_modality_the_model_lacks_and_restores_on_error():
    policy = make_small_policy("pc_dp3")
    with pytest.raises(ValueError, match="the 'pc_dp3' model can mask \\['none', 'point_cloud'\\]"):
        with policy.masked("rgb"):
            pass
    with pytest.raises(RuntimeError), policy.masked("point_cloud"):
        raise RuntimeError("inside")
    assert policy.masked_modality == "none"


def test_ready_for_multistep_actor_wrapper():
    policy = make_small_policy().eval()
    wrapper = MultiStepActorWrapper(policy, n_steps=4)
    td = make_obs((2,))
    td["is_init"] = torch.ones(2, 1, dtype=torch.bool)
    out = wrapper(td)
    chunk = out[keys.ACTION_CHUNK_KEY].clone()
    assert out["action"].shape == (2, ACTION_DIM)
    torch.testing.assert_close(out["action"], chunk[:, 0])
    # the next steps come from the cache without a new sample
    for i in range(1, 4):
        out.set("is_init", torch.zeros(2, 1, dtype=torch.bool))
        out = wrapper(out)
        torch.testing.assert_close(out["action"], chunk[:, i])


def test_the_condition_is_computed_once_per_chunk(monkeypatch):
    policy = make_small_policy(num_inference_steps=5).eval()
    caches, forwards = [], []
    original = policy.unet.condition_cache
    monkeypatch.setattr(
        policy.unet, "condition_cache", lambda g: caches.append(g.shape) or original(g)
    )
    policy.unet.register_forward_pre_hook(
        lambda m, args, kwargs: forwards.append(len(args) < 3 and "cond_cache" in kwargs),
        with_kwargs=True,
    )
    policy(make_obs((2,)))
    assert len(caches) == 1 and forwards == [True] * 5  # every step reads the cached share


def test_compiled_sampler_gives_the_eager_chunk():
    # one torch.compile'd denoising step (inductor, CPU): the same chunk for the same noise;
    # two U-Net levels keep the compile short
    torch.manual_seed(0)
    policy = make_small_policy(down_dims=(16, 32)).eval()
    obs = make_obs((3,))
    cond = policy.encode(obs)
    runs = (("ddpm", 10), ("ddim", 4))

    def chunks():
        out = [
            policy.sample(
                cond, sampler=s, num_inference_steps=n, generator=torch.Generator().manual_seed(1)
            )
            for s, n in runs
        ]
        torch.manual_seed(5)
        return [*out, policy(obs.clone())[keys.ACTION_CHUNK_KEY]]

    eager = chunks()
    assert not policy.sampler_compiled
    assert policy.compile_sampler().sampler_compiled
    compiled = chunks()
    for a, b in zip(eager, compiled, strict=True):
        torch.testing.assert_close(b, a, rtol=0, atol=1e-4)
    assert not torch.equal(eager[0], eager[1])  # the two samplers really differ
    policy.compile_sampler(False)
    torch.manual_seed(5)
    assert torch.equal(policy(obs.clone())[keys.ACTION_CHUNK_KEY], eager[-1])


def _proprio_seen(policy, obs, *, draws: int) -> torch.Tensor:
    """What the proprio MLP receives over ``draws`` calls of ``encode``: ``[draws, *B, To, Dp]``."""
    seen = []
    hook = policy.obs_encoder.proprio_encoder.register_forward_pre_hook(
        lambda _module, args: seen.append(args[0].detach().clone())
    )
    try:
        for _ in range(draws):
            policy.encode(obs)
    finally:
        hook.remove()
    return torch.stack(seen)


def test_proprio_noise_has_its_std_in_training_and_is_off_at_inference():
    torch.manual_seed(0)
    obs = make_obs((16,), n_obs_steps=2)
    clean = make_small_policy("pc_dp3", n_obs_steps=2)
    noisy = make_small_policy("pc_dp3", n_obs_steps=2, proprio_noise=0.1)
    noisy.load_state_dict(clean.state_dict())
    clean.train()
    reference = _proprio_seen(clean, obs, draws=2)
    assert torch.equal(reference[0], reference[1])  # no noise unless asked for
    noisy.train()
    seen = _proprio_seen(noisy, obs, draws=20)
    noise = seen - reference[0]
    # the measured std of the added noise, over 20 x 16 x 2 x 9 draws, is the configured one
    assert abs(noise.std().item() - 0.1) < 0.005
    assert abs(noise.mean().item()) < 0.005
    assert not torch.equal(seen[0], seen[1])  # a fresh draw per call
    noisy.eval()
    assert torch.equal(_proprio_seen(noisy, obs, draws=1)[0], reference[0])
    # the training loss sees the noise, sampling does not: same chunk as the clean network
    torch.manual_seed(1)
    a = noisy(obs.select(*noisy.in_keys))[keys.ACTION_CHUNK_KEY]
    torch.manual_seed(1)
    b = clean.eval()(obs.select(*clean.in_keys))[keys.ACTION_CHUNK_KEY]
    assert torch.equal(a, b)


@pytest.mark.parametrize("value", [-0.1, float("nan"), float("inf"), True])
def test_bad_proprio_noise_is_named(value):
    with pytest.raises(ConfigError, match="proprio_noise: got .*expected a finite number >= 0"):
        make_small_policy("pc_dp3", proprio_noise=value)


# ------------------------------------------------------------------ TorchRL contracts
def test_select_out_keys_keeps_only_the_chunk():
    policy = make_small_policy().eval()
    out = policy.select_out_keys(keys.ACTION_CHUNK_KEY)(make_obs((2,)))
    assert out[keys.ACTION_CHUNK_KEY].shape == (2, 4, ACTION_DIM)
    assert keys.ACTION_PRED_KEY not in out.keys()
    assert policy.out_keys == [keys.ACTION_CHUNK_KEY]


def test_deterministic_interaction_repeats_actions_and_the_default_samples():
    from tensordict.nn import InteractionType, set_interaction_type

    policy = make_small_policy().eval()
    obs = make_obs((2,))
    with set_interaction_type(InteractionType.DETERMINISTIC):
        a = policy(obs.clone())[keys.ACTION_PRED_KEY]
        torch.randn(7)  # the global stream moves between the calls: no effect
        b = policy(obs.clone())[keys.ACTION_PRED_KEY]
    assert torch.equal(a, b)
    c = policy(obs.clone())[keys.ACTION_PRED_KEY]  # default: a sample from fresh noise
    d = policy(obs.clone())[keys.ACTION_PRED_KEY]
    assert not torch.equal(c, d) and not torch.equal(a, c)
    with set_interaction_type(InteractionType.RANDOM):  # what TorchRL's collectors set
        e = policy(obs.clone())[keys.ACTION_PRED_KEY]
    assert not torch.equal(a, e)


def test_a_user_built_tensordict_sequential_serves_as_obs_encoder():
    from tensordict.nn import TensorDictModule as Mod
    from tensordict.nn import TensorDictSequential

    from dipole_trl.policy import DiffusionPolicy

    ref = make_small_policy()
    enc = ref.obs_encoder
    seq = TensorDictSequential(
        Mod(enc.rgb_encoder, in_keys=[keys.RGB_KEY], out_keys=["z_rgb"]),
        Mod(enc.point_encoder, in_keys=[keys.POINT_CLOUD_KEY], out_keys=["z_pc"]),
        Mod(enc.dropout, in_keys=["z_rgb", "z_pc"], out_keys=["z_rgb", "z_pc"]),
        Mod(enc.fusion, in_keys=["z_rgb", "z_pc"], out_keys=["z_vis"]),
        Mod(enc.proprio_encoder, in_keys=[keys.PROPRIO_KEY], out_keys=["z_q"]),
        Mod(lambda v, q: torch.cat([v, q], -1), in_keys=["z_vis", "z_q"], out_keys=["cond"]),
        selected_out_keys=["cond"],
    )
    seq.step_dim = enc.step_dim  # the feature size the policy's U-Net is built for
    policy = DiffusionPolicy(seq, ref.unet, ref.scheduler, ref.config)
    obs = make_obs((2,))
    ref.eval(), policy.eval()
    torch.testing.assert_close(policy.encode(obs), ref.encode(obs), rtol=0, atol=0)
    torch.manual_seed(3)
    a = ref(obs.clone())[keys.ACTION_CHUNK_KEY]
    torch.manual_seed(3)
    b = policy(obs.clone())[keys.ACTION_CHUNK_KEY]
    torch.testing.assert_close(a, b)
    # and it trains: the gradient reaches the user's modules
    DiffusionLoss(policy.train())(obs)["loss_diffusion"].backward()
    assert all(p.grad is not None for p in enc.proprio_encoder.parameters())
    assert all(p.grad is not None for p in enc.fusion.parameters())


def test_an_obs_encoder_module_without_a_feature_size_is_refused_by_name():
    from tensordict.nn import TensorDictModule as Mod

    from dipole_trl.policy import DiffusionPolicy

    ref = make_small_policy("pc_dp3")
    bare = Mod(torch.nn.Identity(), in_keys=[keys.PROPRIO_KEY], out_keys=["cond"])
    with pytest.raises(TypeError, match="declare its per-step feature size as an int attribute step_dim"):
        DiffusionPolicy(bare, ref.unet, ref.scheduler, ref.config)
    alien = Mod(torch.nn.Identity(), in_keys=[("observation", "tactile")], out_keys=["cond"])
    alien.step_dim = 8
    with pytest.raises(KeyError, match="tactile"):
        DiffusionPolicy(alien, ref.unet, ref.scheduler, ref.config)


def _host_calls_of_a_chunk(policy, cond, monkeypatch, **kwargs) -> dict[str, int]:
    """Counts the calls that build a tensor from host data or wait for the device, in one
    ``policy.sample`` call (after a first call that builds what is kept)."""
    counts = dict.fromkeys(["tensor", "as_tensor", "item", "tolist", "bool", "cpu", "table"], 0)

    def counted(name, real):
        def wrapper(*args, **kw):
            counts[name] += 1
            return real(*args, **kw)

        return wrapper

    policy.sample(cond, **kwargs)
    monkeypatch.setattr(torch, "tensor", counted("tensor", torch.tensor))
    real_as_tensor = torch.as_tensor

    def as_tensor(data, *args, **kw):  # a tensor already on its device is not a copy
        counts["as_tensor"] += not isinstance(data, torch.Tensor)
        return real_as_tensor(data, *args, **kw)

    monkeypatch.setattr(torch, "as_tensor", as_tensor)
    for name, attr in (("item", "item"), ("tolist", "tolist"), ("bool", "__bool__"), ("cpu", "cpu")):
        monkeypatch.setattr(torch.Tensor, attr, counted(name, getattr(torch.Tensor, attr)))
    monkeypatch.setattr(
        policy.scheduler, "step_table", counted("table", policy.scheduler.step_table)
    )
    try:
        policy.sample(cond, **kwargs)
    finally:
        monkeypatch.undo()
    return counts


@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_the_denoising_loop_builds_no_tensor_and_never_syncs(sampler, monkeypatch):
    # Before: torch.tensor(t, device=...) at every step (a host-to-device copy and a sync on
    # CUDA, 100 per DDPM chunk) and the step table rebuilt for every chunk.
    torch.manual_seed(0)
    policy = make_small_policy("pc_dp3").eval()
    cond = torch.randn(2, policy.global_cond_dim)
    for steps in (2, 10):
        counts = _host_calls_of_a_chunk(
            policy, cond, monkeypatch, sampler=sampler, num_inference_steps=steps
        )
        assert counts == dict.fromkeys(counts, 0), (steps, counts)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_a_cuda_chunk_runs_under_the_sync_debug_mode():
    torch.manual_seed(0)
    policy = make_small_policy("pc_dp3").eval().cuda()
    cond = torch.randn(2, policy.global_cond_dim, device="cuda")
    for sampler in ("ddpm", "ddim"):  # builds the kept tables
        policy.sample(cond, sampler=sampler, num_inference_steps=10)
    torch.cuda.set_sync_debug_mode("error")
    try:
        policy.sample(cond, sampler="ddpm", num_inference_steps=10)
        policy.sample(cond, sampler="ddim", num_inference_steps=10)
    finally:
        torch.cuda.set_sync_debug_mode("default")


def test_spatial_softmax_pooling_finds_a_bright_spot_and_trains_the_resnet():
    from dipole_trl.modules.encoders import ResNet18Encoder, SpatialSoftmax

    pool = SpatialSoftmax(1, 1)
    torch.nn.init.ones_(pool.keypoints.weight)
    torch.nn.init.zeros_(pool.keypoints.bias)
    feature = torch.zeros(1, 1, 5, 5)
    feature[0, 0, 4, 0] = 50.0  # bottom-left pixel
    np.testing.assert_allclose(pool(feature).detach().numpy(), [[-1.0, 1.0]], atol=1e-4)
    enc = ResNet18Encoder(pool="spatial_softmax")
    out = enc(torch.randn(2, 3, 96, 96))
    assert out.shape == (2, 512)
    out.square().sum().backward()
    assert enc.net.conv1.weight.grad.abs().sum() > 0
    policy = make_policy("dipole", action_dim=9, proprio_dim=9, image_size=64, rgb_pool="spatial_softmax")
    assert policy.config.encoder.rgb_pool == "spatial_softmax"
    assert make_policy("dipole", action_dim=9, proprio_dim=9).config.encoder.rgb_pool == "avg"
    with pytest.raises(ConfigError, match="rgb_pool"):
        make_policy("pc_dp3", action_dim=9, proprio_dim=9, rgb_pool="avg")
