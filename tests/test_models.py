"""The model registry: one class and one builder a model, read by the config, the policy, the tables."""

from __future__ import annotations

import doctest
from dataclasses import dataclass

import pytest
import torch
from _policy_utils import make_obs
from torch import nn

from dipole_trl import (
    EMA,
    DiffusionLoss,
    PolicyConfig,
    make_lr_scheduler,
    make_optimizer,
    make_policy,
)
from dipole_trl.configs import encoders as models
from dipole_trl.configs.encoders import (
    DipoleConfig,
    EncoderConfig,
    model_class,
    model_names,
    register_model,
    registered,
)
from dipole_trl.configs.policy import MODEL_NAMES, ConfigError
from dipole_trl.experiments.tables import display_name
from dipole_trl.modules import builders
from dipole_trl.modules.builders import encoder_builder
from dipole_trl.modules.condition import ObservationEncoder
from dipole_trl.modules.encoders import ProprioEncoder
from dipole_trl.train import update


# ---------------------------------------------------------------- a model of this test alone
class _MeanPointEncoder(nn.Module):
    """``[*B, To, N, 3] -> [*B, To, out_dim]``: a per-point linear layer, mean-pooled."""

    def __init__(self, out_dim: int) -> None:
        super().__init__()
        self.proj = nn.Linear(3, out_dim)
        self.out_dim = out_dim

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.proj(points).mean(-2)


@dataclass(frozen=True)
class ToyConfig(EncoderConfig):
    """The whole model: its options and parts, in one class."""

    name = "toy_mean_points"
    display_name = "Toy mean-pooled points"
    table_order = 55  # between pc_dp3 and pc_ponderv2
    points, point_encoder = True, "mean"
    point_feature_dim: int = 16


@encoder_builder(ToyConfig)
def _build_toy(cfg: PolicyConfig) -> ObservationEncoder:
    return ObservationEncoder(
        ProprioEncoder(cfg.proprio_dim, cfg.proprio_feature_dim),
        point_encoder=_MeanPointEncoder(cfg.encoder.point_feature_dim),
    )


TOY = ToyConfig
SMALL = dict(image_size=32, num_points=64, down_dims=(16, 32), num_inference_steps=2)


def test_a_model_registered_in_one_place_builds_and_trains_one_step():
    with registered(TOY):
        cfg = PolicyConfig.for_model("toy_mean_points", action_dim=9, proprio_dim=9, **SMALL)
        assert cfg.encoder == ToyConfig(point_feature_dim=16) and not cfg.uses_rgb
        assert "dropout_p" not in cfg.to_dict()  # only its own options
        assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
        with pytest.raises(ConfigError, match="fusion_dim: got 128, but the 'toy_mean_points'"):
            PolicyConfig.for_model("toy_mean_points", fusion_dim=128)

        policy = make_policy("toy_mean_points", action_dim=9, proprio_dim=9, **SMALL)
        assert isinstance(policy.obs_encoder.point_encoder, _MeanPointEncoder)
        assert policy.global_cond_dim == 3 * (16 + 64)
        # one training step through the recipe's own step (dipole_trl.train.update: loss,
        # optimizer, schedule, EMA)
        loss_fn = DiffusionLoss(policy)
        optimizer = make_optimizer(policy, lr=1e-3)
        scheduler = make_lr_scheduler(optimizer, num_training_steps=10, num_warmup_steps=0)
        ema = EMA(policy)
        before = policy.obs_encoder.point_encoder.proj.weight.detach().clone()
        batch = make_obs((4,))
        loss, norms = update(
            policy, batch, micro_loss=lambda b: loss_fn(b)["loss_diffusion"],
            optimizer=optimizer, scheduler=scheduler, ema=ema, grad_norms=True,
        )  # fmt: skip
        assert torch.isfinite(loss) and norms["point_encoder"] > 0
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


def test_registry_refuses_a_duplicate_a_partless_model_and_an_unknown_name():
    @dataclass(frozen=True)
    class Again(DipoleConfig):
        name = "dipole"

    with pytest.raises(ValueError, match="'dipole' is registered already"):
        register_model(Again)

    @dataclass(frozen=True)
    class Nothing(EncoderConfig):
        name, display_name = "nothing", "Nothing"

    with pytest.raises(ValueError, match="'nothing' needs rgb = True or points = True"):
        register_model(Nothing)
    with pytest.raises(ValueError, match="model: got 'nope', expected one of"):
        model_class("nope")


def test_a_model_without_a_builder_is_refused_by_name_and_a_derived_one_builds_like_its_base():
    @dataclass(frozen=True)
    class Orphan(EncoderConfig):
        name, display_name, points = "orphan", "Orphan", True

    with registered(Orphan), pytest.raises(LookupError, match="no encoder builder for Orphan"):
        make_policy("orphan", action_dim=9, proprio_dim=9, **SMALL)

    @dataclass(frozen=True)
    class WideDipole(DipoleConfig):
        name, display_name = "wide_dipole", "Wide DIPOLE"
        fusion_dim: int = 64
        num_heads: int = 4

    with registered(WideDipole):
        policy = make_policy("wide_dipole", action_dim=9, proprio_dim=9, **SMALL)
        assert policy.obs_encoder.fusion.rgb_queries_pc.num_heads == 4
    assert builders.build_dipole_family in builders._BUILDERS.values()


def test_every_builtin_model_is_one_entry_with_its_paper_name():
    assert set(MODEL_NAMES) == set(model_names())
    assert display_name("dipole") == "DIPOLE" and display_name("pc_dp3") == "PointCloud_DP3"
    assert model_class("dipole_no_dropout").fixed == {"dropout_p": 0.0}
    assert PolicyConfig.for_model("dipole_no_dropout").encoder.dropout_p == 0.0
    with pytest.raises(ConfigError, match="fixes it at 0.0"):
        PolicyConfig.for_model("dipole_no_dropout", dropout_p=0.5)


def test_docstring_examples_run():
    failed, attempted = doctest.testmod(models, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert attempted > 0 and failed == 0


# ------------------------------------------------- a model published as an entry point
_PLUGIN = '''
"""A model package of its own: one class and one builder, published as an entry point."""
from dataclasses import dataclass

from torch import nn

from dipole_trl.configs.encoders import EncoderConfig
from dipole_trl.modules.builders import encoder_builder
from dipole_trl.modules.condition import ObservationEncoder
from dipole_trl.modules.encoders import ProprioEncoder


class MeanPoints(nn.Module):
    def __init__(self, out_dim):
        super().__init__()
        self.proj, self.out_dim = nn.Linear(3, out_dim), out_dim

    def forward(self, points):
        return self.proj(points).mean(-2)


@dataclass(frozen=True)
class MeanPointsConfig(EncoderConfig):
    name, display_name, table_order = "plugin_mean_points", "Plugin mean-pooled points", 56
    points, point_encoder = True, "mean"
    point_feature_dim: int = 16


@encoder_builder(MeanPointsConfig)
def build(cfg):
    return ObservationEncoder(
        ProprioEncoder(cfg.proprio_dim, cfg.proprio_feature_dim),
        point_encoder=MeanPoints(cfg.encoder.point_feature_dim),
    )
'''


def _publish_plugin(root):
    """The package and its installed metadata, as ``pip install`` would leave them."""
    (root / "toy_model_plugin.py").write_text(_PLUGIN)
    info = root / "toy_model_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-model-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[dipole_trl.models]\nplugin_mean_points = toy_model_plugin:MeanPointsConfig\n"
    )


@pytest.fixture
def plugin_on_path(tmp_path, monkeypatch):
    _publish_plugin(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(models, "_plugins_loaded", False)
    monkeypatch.setattr(models, "_FROM_ENTRY_POINTS", [])
    yield tmp_path
    models._REGISTRY.pop("plugin_mean_points", None)


def test_an_entry_point_model_is_registered_on_first_lookup(plugin_on_path):
    assert "plugin_mean_points" not in models._REGISTRY
    policy = make_policy("plugin_mean_points", action_dim=9, proprio_dim=9, **SMALL)
    assert type(policy.obs_encoder.point_encoder).__name__ == "MeanPoints"
    assert "plugin_mean_points" in models.process_wide_model_names()
    assert display_name("plugin_mean_points") == "Plugin mean-pooled points"


def test_the_grid_accepts_an_entry_point_and_refuses_a_model_of_this_process_only(plugin_on_path):
    from dipole_trl.experiments.grid import GridError, check_names

    check_names(["plugin_mean_points"], ["close_box"], ["L0"], [42])
    with registered(TOY):
        with pytest.raises(GridError, match="'toy_mean_points' is registered in this process only"):
            check_names(["toy_mean_points"], ["close_box"], ["L0"], [42])


def test_an_entry_point_that_is_no_model_class_is_refused_by_name(tmp_path, monkeypatch):
    _publish_plugin(tmp_path)
    (tmp_path / "toy_model_plugin-0.1.dist-info" / "entry_points.txt").write_text(
        "[dipole_trl.models]\nplugin_mean_points = toy_model_plugin:build\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(models, "_plugins_loaded", False)
    with pytest.raises(TypeError, match="entry point plugin_mean_points = 'toy_model_plugin:build'.*got function, expected an EncoderConfig class"):
        model_names()


@pytest.mark.slow
def test_an_entry_point_model_trains_and_evaluates_as_a_grid_cell(tmp_path):
    """The grid's cell is a new process: it finds the model through the entry point alone."""
    import json
    import os
    import subprocess
    import sys

    plugin = tmp_path / "site"
    plugin.mkdir()
    _publish_plugin(plugin)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "PYTHONPATH": os.pathsep.join([str(plugin), *filter(None, [os.environ.get("PYTHONPATH")])])}
    cmd = [sys.executable, "-m", "dipole_trl.experiments.grid", "--models", "plugin_mean_points",
           "--tasks", "close_box", "--levels", "L0", "--seeds", "42", "--preset", "smoke",
           "--out", str(tmp_path / "grid"), "--", "--eval-trials", "2"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads((tmp_path / "grid" / "plugin_mean_points" / "close_box-L0" / "seed42"
                          / "results.json").read_text())
    assert results["model"] == "plugin_mean_points"
    assert {row["split"] for row in results["rows"]} >= {"iid", "ood"}
