import math

import pytest
import torch
from _policy_utils import make_small_policy

from dipole_trl import EMA, make_lr_scheduler, make_optimizer
from dipole_trl.optim import ema_decay


def test_ema_decay_formula():
    assert ema_decay(0) == 0.0
    assert ema_decay(10) == pytest.approx(1 - 11**-0.75)
    assert ema_decay(10**9) == 0.9999


def test_ema_update_is_the_weighted_average():
    net = torch.nn.Linear(3, 2)
    ema = EMA(net)
    history = [ema.module.weight.clone()]
    for step in range(5):
        with torch.no_grad():
            net.weight.add_(1.0)
        expected = ema_decay(step) * history[-1] + (1 - ema_decay(step)) * net.weight
        ema.update(net)
        torch.testing.assert_close(ema.module.weight, expected)
        history.append(ema.module.weight.clone())
    assert ema.step == 5
    assert not any(p.requires_grad for p in ema.module.parameters())


def test_ema_of_a_policy_copies_normalization_and_restores_step():
    policy = make_small_policy("pc_dp3")
    ema = EMA(policy)
    with torch.no_grad():
        policy.action_normalizer.scale.fill_(3.0)
    ema.update(policy)
    assert torch.equal(ema.module.action_normalizer.scale, policy.action_normalizer.scale)
    ema.update(policy)
    restored = EMA(make_small_policy("pc_dp3"))
    restored.load_state_dict(ema.state_dict())
    assert restored.step == 2
    assert torch.equal(
        restored.module.unet.final_conv[1].weight, ema.module.unet.final_conv[1].weight
    )


def test_optimizer_has_paper_settings():
    opt = make_optimizer(torch.nn.Linear(2, 2))
    group = opt.param_groups[0]
    assert isinstance(opt, torch.optim.AdamW)
    assert group["lr"] == 1e-4 and group["betas"] == (0.95, 0.999) and group["weight_decay"] == 1e-6


def test_cosine_schedule_with_warmup():
    opt = make_optimizer(torch.nn.Linear(2, 2))
    sched = make_lr_scheduler(opt, num_training_steps=1500, num_warmup_steps=500)
    lrs = []
    for _ in range(1500):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == 0.0
    assert lrs[250] == pytest.approx(0.5e-4)
    assert lrs[500] == pytest.approx(1e-4)
    assert lrs[1000] == pytest.approx(1e-4 * 0.5 * (1 + math.cos(math.pi * 0.5)))
    assert lrs[-1] < 1e-9 + 1e-4 * (1 - math.cos(math.pi / 1000)) and max(lrs) == pytest.approx(
        1e-4
    )


def test_module_lr_gives_the_rgb_encoder_its_own_scheduled_group():
    policy = make_small_policy("dipole")
    opt = make_optimizer(policy, lr=1e-3, module_lr={"obs_encoder.rgb_encoder": 1e-4})
    rgb = {id(p) for p in policy.obs_encoder.rgb_encoder.parameters()}
    main, slow = opt.param_groups
    assert (main["lr"], slow["lr"]) == (1e-3, 1e-4)
    assert {id(p) for p in slow["params"]} == rgb
    assert not rgb & {id(p) for p in main["params"]}
    assert len(main["params"]) + len(slow["params"]) == len(list(policy.parameters()))
    sched = make_lr_scheduler(opt, num_training_steps=100, num_warmup_steps=10)
    for _ in range(5):
        opt.step()
        sched.step()
    assert main["lr"] == pytest.approx(5e-4) and slow["lr"] == pytest.approx(5e-5)
    with pytest.raises(ValueError, match=r"module_lr names \['obs_encoder.rgb'\]"):
        make_optimizer(policy, module_lr={"obs_encoder.rgb": 1e-4})


def test_autocast_dtype_resolves_precision(monkeypatch):
    from dipole_trl.optim import autocast_dtype

    assert autocast_dtype("fp32", "cpu") is None
    assert autocast_dtype("bf16", "cpu") is torch.bfloat16
    for amx, avx512_bf16, expected in [
        (True, False, torch.bfloat16),  # a Xeon with AMX
        (False, True, torch.bfloat16),  # an EPYC with AVX-512 BF16
        (False, False, None),  # AVX2 only: bf16 would be emulated, slower than fp32
    ]:
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v, raising=False)
        monkeypatch.setattr(
            torch.cpu, "_is_avx512_bf16_supported", lambda v=avx512_bf16: v, raising=False
        )
        assert autocast_dtype("auto", "cpu") is expected, (amx, avx512_bf16)
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported", raising=False)
    monkeypatch.delattr(torch.cpu, "_is_avx512_bf16_supported", raising=False)
    assert autocast_dtype("auto", "cpu") is None  # a torch without the queries: fp32
    with pytest.raises(ValueError, match="precision: got 'fp16', expected one of"):
        autocast_dtype("fp16", "cpu")


def _steps(policy, batch, *, optimized: bool, n: int, bf16: bool) -> list[float]:
    """``n`` recipe-style steps (bf16 autocast, AdamW, EMA) in the plain or optimized form."""
    from dipole_trl import DiffusionLoss

    policy.obs_encoder.rgb_encoder.set_memory_format(
        torch.channels_last if optimized else torch.contiguous_format
    )
    loss_fn = DiffusionLoss(policy)
    opt = make_optimizer(policy, lr=1e-3, fused=None if optimized else False)
    assert opt.defaults["fused"] is optimized
    ema = EMA(policy)
    losses = []
    for _ in range(n):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = loss_fn(batch)["loss_diffusion"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        ema.update(policy)
        losses.append(loss.item())
    return losses


@pytest.mark.parametrize(
    "bf16",
    [False, pytest.param(True, marks=pytest.mark.slow)],  # bf16: ~30 s where the CPU emulates it
    ids=["fp32", "bf16"],
)
def test_optimized_step_is_the_plain_step_within_rounding(bf16):
    # channels-last ResNet, fused AdamW and the foreach EMA copy change the memory layout
    # and the kernels, not the math: same initial weights, same batch, same noise draws
    from _policy_utils import make_obs

    runs = {}
    for optimized in (False, True):
        torch.manual_seed(0)
        policy = make_small_policy("dipole").train()
        initial = torch.cat([p.detach().flatten() for p in policy.parameters()])
        batch = make_obs((4,), generator=torch.Generator().manual_seed(1))
        torch.manual_seed(7)
        runs[optimized] = (_steps(policy, batch, optimized=optimized, n=4, bf16=bf16), policy)
    (plain, plain_policy), (fast, fast_policy) = runs[False], runs[True]
    assert plain_policy.obs_encoder.rgb_encoder.net.conv1.weight.is_contiguous()
    assert fast_policy.obs_encoder.rgb_encoder.net.conv1.weight.is_contiguous(
        memory_format=torch.channels_last
    )
    assert plain[0] > 0
    for a, b in zip(plain, fast):  # bf16 keeps 8 bits of mantissa
        assert b == pytest.approx(a, rel=2e-2 if bf16 else 1e-4)
    # Adam's update has the same size wherever the gradient is near 0, so compare the
    # whole update's direction rather than element by element
    moved = [
        torch.cat([p.detach().flatten() for p in policy.parameters()]) - initial
        for policy in (plain_policy, fast_policy)
    ]
    assert moved[0].abs().max() > 1e-3  # it trained
    # fp32: float rounding only; bf16: two runs whose gradients differ by bf16 rounding
    assert torch.nn.functional.cosine_similarity(*moved, dim=0) > (0.95 if bf16 else 0.999)


def test_grad_accumulation_gives_the_update_of_the_whole_batch(monkeypatch):
    from _policy_utils import make_obs

    from dipole_trl import DiffusionLoss, keys
    from dipole_trl.optim import accumulate_backward

    batch = make_obs((8,), n_obs_steps=3, generator=torch.Generator().manual_seed(0))
    pad = torch.zeros(8, 8, dtype=torch.bool)
    pad[0, 5:] = pad[1, 2:] = pad[6, 7:] = True  # micro-batches with unequal valid counts
    batch[keys.ACTION_PAD_KEY] = pad
    # the loss's draws (noise and diffusion steps) fixed per sample, whatever the split
    g = torch.Generator().manual_seed(1)
    noise, steps = torch.randn(8, 8, 9, generator=g), torch.randint(0, 100, (8,), generator=g)

    def updated(micro_batches):
        torch.manual_seed(0)
        policy = make_small_policy("dipole").eval()  # eval: no modality dropout draw
        # SGD: AdamW's first step is lr * sign(g), which turns the rounding of a gradient
        # entry near 0 into a full-size difference; the equivalence is of the gradient
        optimizer = torch.optim.SGD(policy.parameters(), lr=0.1)
        loss_module, drawn = DiffusionLoss(policy), [0]
        monkeypatch.setattr(
            torch, "randn_like", lambda t, **kw: noise[drawn[0] : drawn[0] + t.shape[0]]
        )
        monkeypatch.setattr(
            policy.scheduler, "sample_timesteps", lambda n, device=None: steps[drawn[0] : drawn[0] + n]
        )

        def loss_fn(chunk):
            loss = loss_module(chunk)["loss_diffusion"]
            drawn[0] += chunk.shape[0]
            return loss

        loss = accumulate_backward(loss_fn, batch, micro_batches)
        grads = [p.grad.clone() for p in policy.parameters() if p.grad is not None]
        optimizer.step()
        return loss, grads, [p.detach().clone() for p in policy.parameters()]

    loss_1, grads_1, params_1 = updated(1)
    for n in (2, 4):
        loss_n, grads_n, params_n = updated(n)
        assert torch.allclose(loss_n, loss_1, rtol=1e-5, atol=1e-7)
        assert len(grads_n) == len(grads_1)
        for a, b in zip(grads_n, grads_1):
            assert torch.allclose(a, b, rtol=1e-4, atol=1e-7)
        for a, b in zip(params_n, params_1):
            assert torch.allclose(a, b, rtol=1e-5, atol=1e-6)  # lr 0.1 x the gradients' tolerance
    with pytest.raises(ValueError, match="micro_batches: got 3 for a batch of 8"):
        accumulate_backward(lambda b: b[keys.ACTION_KEY].sum(), batch, 3)
