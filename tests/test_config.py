"""PolicyConfig: Table S1 once, each model's own options, named refusals, round trips, the window."""

import json

import pytest
import torch
from _policy_utils import SMALL, make_obs
from tensordict import TensorDict

from dipole_trl import DiffusionLoss, PolicyConfig, make_policy
from dipole_trl.checkpoint import build_policy, load_policy, save_checkpoint
from dipole_trl.configs.policy import MODEL_NAMES, ConfigError
from dipole_trl.data import DemonstrationBuffer, DemonstrationWriter
from dipole_trl.keys import ACTION_KEY, DEPTH_KEY, POINT_CLOUD_KEY, PROPRIO_KEY, RGB_KEY


def test_the_defaults_are_table_s1():
    cfg = PolicyConfig()
    assert (cfg.image_size, cfg.num_points) == (256, 4096)
    assert cfg.window == (3, 8, 4)
    assert cfg.down_dims == (256, 512, 1024) and (cfg.kernel_size, cfg.n_groups) == (5, 8)
    enc = cfg.encoder
    assert (enc.dropout_p, enc.dropout_granularity, enc.dropout_keep_one) == (0.2, "step", False)
    assert (enc.fusion_dim, enc.num_heads, enc.point_feature_dim) == (256, 8, 128)
    assert (cfg.num_train_timesteps, cfg.sampler, cfg.num_inference_steps) == (100, "ddpm", 100)


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_round_trip_through_json_and_a_checkpoint(model, tmp_path):
    cfg = PolicyConfig.for_model(model, **SMALL, action_dim=7, proprio_dim=5)
    assert PolicyConfig.from_json(json.dumps(json.loads(cfg.to_json()))) == cfg
    policy = build_policy(cfg)
    path = save_checkpoint(
        tmp_path / "c.pt", {"policy": cfg.to_dict(), "model": policy.state_dict()}
    )
    restored = load_policy(path, ema=False)
    assert restored.config == cfg and isinstance(restored.config.down_dims, tuple)


def test_each_model_has_its_own_options_only():
    assert PolicyConfig.for_model("pc_dp3").encoder.point_feature_dim == 64
    assert PolicyConfig.for_model("dipole_no_dropout").encoder.dropout_p == 0.0
    for model in ("pc_dp3", "rgb_resnet18", "dipole_early_fusion"):
        own = PolicyConfig.for_model(model).to_dict()
        assert not {"dropout_p", "fusion_dim", "num_heads"} & set(own)
    assert "num_heads" not in PolicyConfig.for_model("dipole_concat").to_dict()
    assert "point_feature_dim" not in PolicyConfig.for_model("rgb_resnet18").to_dict()


def test_a_config_of_the_older_flat_form_reads_the_same():
    """Checkpoints and results.json files written before the model classes hold every
    model-dependent field, None where the model lacked it."""
    old = {**PolicyConfig.for_model("pc_dp3").to_dict(), "dropout_p": None, "fusion_dim": None,
           "crop_size": None, "rgb_pool": None}  # fmt: skip
    assert PolicyConfig.from_dict(old) == PolicyConfig.for_model("pc_dp3")
    with pytest.raises(ConfigError, match="dropout_p: got 0.2, but the 'pc_dp3' model has no such"):
        PolicyConfig.from_dict({**old, "dropout_p": 0.2})
    nested = PolicyConfig.for_model("dipole_no_dropout", dropout_p=0.0)
    assert nested.to_dict()["dropout_p"] == 0.0 and "dropout_granularity" not in nested.to_dict()


@pytest.mark.parametrize(
    "model, field, value, says",
    [
        ("dipole_no_dropout", "dropout_p", 0.5, "fixes it at 0.0"),
        ("dipole_no_dropout", "dropout_granularity", "sample", "has no such option"),
        ("dipole_early_fusion", "num_heads", 4, "has no such option"),
        ("dipole_early_fusion", "fusion_dim", 128, "has no such option"),
        ("dipole_early_fusion", "dropout_p", 0.2, "has no such option"),
        ("dipole_concat", "num_heads", 4, "has no such option"),
        ("pc_dp3", "dropout_p", 0.3, "has no such option"),
        ("pc_dp3", "rgb_in_channels", 3, "has no such option"),
        ("rgb_resnet18", "point_feature_dim", 64, "has no such option"),
        ("dipole", "sampler", "euler", "expected one of"),
        ("dipole", "dropout_granularity", "episode", "expected one of"),
        ("dipole", "dropout_p", 1.5, "a probability"),
        ("dipole", "num_heads", 7, "a divisor of fusion_dim=256"),
        ("dipole", "num_inference_steps", 200, "at most num_train_timesteps=100"),
        ("dipole", "n_obs_steps", 0, "an integer >= 1"),
    ],
)
def test_contradictory_or_bad_overrides_are_refused_naming_the_field(model, field, value, says):
    with pytest.raises(ConfigError, match=rf"^{field}: got {value!r}.*{says}"):
        PolicyConfig.for_model(model, **{field: value})
    with pytest.raises(ConfigError, match=rf"^{field}: "):  # make_policy is a function of it
        make_policy(model, action_dim=9, proprio_dim=9, **{field: value})


def test_unknown_fields_and_models_are_listed():
    with pytest.raises(ConfigError, match=r"unknown PolicyConfig fields \['keep_one_modality'\]"):
        PolicyConfig.for_model("dipole", keep_one_modality=True)
    with pytest.raises(ConfigError, match="model: got 'dp4', expected one of"):
        PolicyConfig.for_model("dp4")
    with pytest.raises(ConfigError, match=r"unknown PolicyConfig fields \['extra'\]"):
        PolicyConfig.from_dict({**PolicyConfig().to_dict(), "extra": 1})


def _dataset(root, length=12):
    with DemonstrationWriter(root) as writer:
        for _ in range(2):
            writer.add_episode(
                TensorDict(
                    {
                        ACTION_KEY: torch.randn(length, 9),
                        PROPRIO_KEY: torch.randn(length, 9),
                        RGB_KEY: torch.randint(0, 255, (length, 3, 32, 32), dtype=torch.uint8),
                        DEPTH_KEY: torch.rand(length, 32, 32),
                        POINT_CLOUD_KEY: torch.randn(length, 64, 3),
                    },
                    [length],
                )
            )
    return root


def test_the_buffer_takes_its_window_and_keys_from_the_config(tmp_path):
    cfg = PolicyConfig.for_model("pc_dp3", **SMALL, n_obs_steps=2, horizon=8, n_action_steps=4)
    buffer = DemonstrationBuffer.for_policy(_dataset(tmp_path / "d"), cfg, batch_size=4, seed=0)
    batch = buffer.sample()
    assert batch[ACTION_KEY].shape == (4, 8, 9) and batch[PROPRIO_KEY].shape == (4, 2, 9)
    assert batch[POINT_CLOUD_KEY].shape == (4, 2, 64, 3)
    # only what the policy reads: no RGB, no depth map for the point-cloud model
    assert RGB_KEY not in batch.keys(True) and DEPTH_KEY not in batch.keys(True)
    loss = DiffusionLoss(build_policy(cfg))(batch)["loss_diffusion"]
    assert torch.isfinite(loss)
    with pytest.raises(TypeError, match="'horizon' comes from the config"):
        DemonstrationBuffer.for_policy(tmp_path / "d", cfg, horizon=16)


def test_a_batch_of_another_window_is_refused_before_the_networks_run():
    policy = make_policy("dipole", action_dim=9, proprio_dim=9, **SMALL)  # To 3, T 8
    with pytest.raises(ValueError, match=r"'action'.*got shape \[2, 16, 9\], expected \[2, 8, 9\]"):
        DiffusionLoss(policy)(make_obs((2,), horizon=16))
    with pytest.raises(ValueError, match="To=3"):
        DiffusionLoss(policy)(make_obs((2,), n_obs_steps=2))
