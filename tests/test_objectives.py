import pytest
import torch
from _policy_utils import make_obs, make_small_policy

from dipole_trl import DiffusionLoss, keys, make_optimizer


def _loss_at(loss_fn, batch, seed=0):
    torch.manual_seed(seed)  # same timesteps, noise and dropout masks every time
    return loss_fn(batch)["loss_diffusion"]


def test_loss_is_epsilon_mse():
    policy = make_small_policy("pc_dp3")
    batch = make_obs((3,))
    loss = _loss_at(DiffusionLoss(policy), batch)
    # recompute by hand with the same draws
    torch.manual_seed(0)
    cond = policy.encode(batch)
    target = policy.normalize_action(batch[keys.ACTION_KEY])
    noise = torch.randn_like(target)
    t = policy.scheduler.sample_timesteps(3, target.device)
    pred = policy.predict_noise(policy.scheduler.add_noise(target, noise, t), t, cond)
    torch.testing.assert_close(loss, (pred - noise).pow(2).mean())
    assert loss.ndim == 0 and torch.isfinite(loss)


def test_pad_mask_excludes_padded_steps():
    policy = make_small_policy("pc_dp3")
    batch = make_obs((4,))
    batch[keys.ACTION_PAD_KEY][:, 6:] = True
    batch[keys.ACTION_KEY][:, 6:] = 3.0  # padding far off the data: large errors there
    torch.manual_seed(0)
    err = DiffusionLoss(policy, reduction="none", mask_padding=False)(batch)["loss_diffusion"]
    assert err.shape == (4, 8, 9)
    masked = _loss_at(DiffusionLoss(policy), batch)
    torch.testing.assert_close(masked, err[:, :6].mean())
    unmasked = _loss_at(DiffusionLoss(policy, mask_padding=False), batch)
    torch.testing.assert_close(unmasked, err.mean())
    assert not torch.isclose(masked, unmasked)
    torch.manual_seed(0)
    zeroed = DiffusionLoss(policy, reduction="none")(batch)["loss_diffusion"]
    assert (zeroed[:, 6:] == 0).all() and torch.equal(zeroed[:, :6], err[:, :6])


def test_set_keys_and_missing_keys():
    loss_fn = DiffusionLoss(make_small_policy("pc_dp3"))
    batch = make_obs((2,))
    batch.rename_key_(keys.ACTION_KEY, "target")
    with pytest.raises(KeyError, match="missing key 'action'"):
        loss_fn(batch)
    loss_fn.set_keys(action="target")
    assert torch.isfinite(loss_fn(batch)["loss_diffusion"])
    assert "target" in loss_fn.in_keys
    batch[keys.ACTION_PAD_KEY] = torch.zeros(2, 8)  # float, not bool
    with pytest.raises(
        TypeError, match="'action_is_pad': got dtype torch.float32, expected torch.bool"
    ):
        loss_fn(batch)


def test_loss_falls_on_a_fixed_batch():
    torch.manual_seed(0)
    policy = make_small_policy("dipole")
    loss_fn = DiffusionLoss(policy)
    batch = make_obs((2, 2))
    opt = make_optimizer(policy, lr=1e-3)
    first = _loss_at(loss_fn, batch).item()
    for step in range(150):
        opt.zero_grad()
        _loss_at(loss_fn, batch).backward()
        opt.step()
        if step % 10 == 9 and _loss_at(loss_fn, batch).item() < 0.1 * first:
            break
    last = _loss_at(loss_fn, batch).item()
    assert last < 0.1 * first, (first, last)


def test_bf16_autocast_keeps_the_loss_fp32_and_close_to_fp32():
    policy = make_small_policy("dipole")
    loss_fn = DiffusionLoss(policy)
    batch = make_obs((4,))
    full = _loss_at(loss_fn, batch)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        half = _loss_at(loss_fn, batch)
    assert half.dtype == torch.float32 and torch.isfinite(half)
    assert half.item() != full.item()  # the networks really ran in bf16
    # same draws: bf16's ~3 significant digits move the loss by well under 5 %
    assert abs(half.item() - full.item()) < 0.05 * full.item()
    half.backward()
    grads = [p.grad for p in policy.obs_encoder.rgb_encoder.parameters() if p.grad is not None]
    assert grads and all(g.dtype == torch.float32 and torch.isfinite(g).all() for g in grads)
