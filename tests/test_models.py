"""Tests of dipole_trl.models: one registry entry per model, read by the config, the builder and the tables."""

from __future__ import annotations

import doctest

import pytest
import torch
from _policy_utils import make_obs
from torch import nn

from dipole_trl import DiffusionLoss, EMA, PolicyConfig, make_lr_scheduler, make_optimizer, make_policy
from dipole_trl import models
from dipole_trl.config import MODEL_NAMES, ConfigError
from dipole_trl.experiments.tables import display_name
from dipole_trl.models import ModelSpec, model_names, model_spec, register_model, registered
from dipole_trl.modules.condition import ObservationEncoder
from dipole_trl.modules.encoders import ProprioEncoder


# ---------------------------------------------------------------- a model of this test alone
class _MeanPointEncoder(nn.Module):
    """``[*B, To, N, 3] -> [*B, To, out_dim]``: a per-point linear layer, mean-pooled."""

    def __init__(self, out_dim: int) -> None:
        super().__init__()
        self.proj = nn.Linear(3, out_dim)
        self.out_dim = out_dim

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.proj(points).mean(-2)


def _build_toy(cfg: PolicyConfig) -> ObservationEncoder:
    return ObservationEncoder(
        ProprioEncoder(cfg.proprio_dim, cfg.proprio_feature_dim),
        point_encoder=_MeanPointEncoder(cfg.point_feature_dim),
    )


TOY = ModelSpec(
    "toy_mean_points",
    display_name="Toy mean-pooled points",
    build_encoder=_build_toy,
    points=True,
    point_encoder="mean",
    defaults={"point_feature_dim": 16},
    table_order=55,  # between pc_dp3 and pc_ponderv2
)
SMALL = dict(image_size=32, num_points=64, down_dims=(16, 32), num_inference_steps=2)


def test_a_model_registered_in_one_place_builds_and_trains_one_step():
    with registered(TOY):
        cfg = PolicyConfig.for_model("toy_mean_points", action_dim=9, proprio_dim=9, **SMALL)
        assert cfg.point_feature_dim == 16 and cfg.dropout_p is None and not cfg.uses_rgb
        assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
        with pytest.raises(ConfigError, match="fusion_dim: got 128, but the 'toy_mean_points'"):
            PolicyConfig.for_model("toy_mean_points", fusion_dim=128)

        policy = make_policy("toy_mean_points", action_dim=9, proprio_dim=9, **SMALL)
        assert isinstance(policy.obs_encoder.point_encoder, _MeanPointEncoder)
        assert policy.global_cond_dim == 3 * (16 + 64)
        # one training step through the package's training parts (loss, optimizer,
        # schedule, EMA), as the recipe takes it
        loss_fn = DiffusionLoss(policy)
        optimizer = make_optimizer(policy, lr=1e-3)
        scheduler = make_lr_scheduler(optimizer, num_training_steps=10, num_warmup_steps=0)
        ema = EMA(policy)
        before = policy.obs_encoder.point_encoder.proj.weight.detach().clone()
        batch = make_obs((4,))
        loss = loss_fn(batch)["loss_diffusion"]
        loss.backward()
        optimizer.step(), scheduler.step(), ema.update(policy)
        assert torch.isfinite(loss)
        assert not torch.equal(policy.obs_encoder.point_encoder.proj.weight, before)
        chunk = policy.eval()(batch.exclude("action"))["action_chunk"]
        assert chunk.shape == (4, 4, 9)
        # the tables read the same entry
        assert display_name("toy_mean_points") == "Toy mean-pooled points"
        order = model_names()
        assert order.index("pc_dp3") < order.index("toy_mean_points") < order.index("pc_ponderv2")
    # gone with the block: nothing leaks into the other tests
    assert "toy_mean_points" not in model_names() and "toy_mean_points" not in MODEL_NAMES
    with pytest.raises(ConfigError, match="model: got 'toy_mean_points'"):
        PolicyConfig.for_model("toy_mean_points")


def test_registry_refuses_a_duplicate_and_an_unknown_field_by_name():
    with pytest.raises(ValueError, match="'dipole' is registered already"):
        register_model(ModelSpec("dipole", "again", _build_toy, points=True))
    with pytest.raises(ValueError, match=r"\['hidden_dim'\] are not model-dependent fields"):
        ModelSpec("bad", "bad", _build_toy, points=True, defaults={"hidden_dim": 3})
    with pytest.raises(ValueError, match="model: got 'nope', expected one of"):
        model_spec("nope")


def test_every_builtin_model_is_one_entry_with_its_paper_name():
    assert set(MODEL_NAMES) == set(model_names())
    assert display_name("dipole") == "DIPOLE" and display_name("pc_dp3") == "PointCloud_DP3"
    assert model_spec("dipole_no_dropout").fixed == {"dropout_p": 0.0}
    assert PolicyConfig.for_model("dipole_no_dropout").dropout_p == 0.0
    with pytest.raises(ConfigError, match="fixes it at 0.0"):
        PolicyConfig.for_model("dipole_no_dropout", dropout_p=0.5)


def test_docstring_examples_run():
    failed, attempted = doctest.testmod(models, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert attempted > 0 and failed == 0
