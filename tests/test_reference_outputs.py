"""Stored reference outputs: the ``dipole`` and ``pc_dp3`` smoke models' numbers cannot move silently.

At a fixed seed, each model (the sizes of the recipe's ``smoke`` preset) is built, its
normalization set from fixed statistics, and on one fixed batch it gives:

- ``loss``: :class:`~dipole_trl.objectives.DiffusionLoss` in training mode (modality
  dropout, timesteps and noise drawn from the seeded stream);
- ``action_pred`` ``[2, T, Da]`` and ``action_chunk`` ``[2, Ta, Da]``: a sample in
  evaluation mode (DDIM, 2 steps, from seeded Gaussian noise).

The numbers are stored in ``tests/artifacts/reference_outputs.json`` and compared with a
tolerance (fp32 on the CPU, one intra-op thread, so the sums run in one order). A change
that moves them (parameter initialization order, normalization, the loss, the sampler)
fails here; when the change is meant, regenerate the file and say why in the commit::

    PYTHONPATH=src python tests/test_reference_outputs.py --regenerate
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from dipole_trl import DiffusionLoss, keys, make_policy

ARTIFACT = Path(__file__).parent / "artifacts" / "reference_outputs.json"
MODELS = ("dipole", "pc_dp3")
SEED = 1234
BATCH = 2
DA = DP = 9
# the policy fields of the recipe's ``smoke`` preset (written here, so a preset edit does
# not move the reference)
SMOKE = dict(
    image_size=32,
    num_points=64,
    n_obs_steps=2,
    horizon=8,
    n_action_steps=4,
    down_dims=(16, 32, 64),
    sampler="ddim",
    num_inference_steps=2,
)
RTOL, ATOL = 1e-4, 1e-5


def _batch() -> TensorDict:
    """The fixed batch (its own generator: independent of the global stream)."""
    g = torch.Generator().manual_seed(SEED)
    to, t, s, n = SMOKE["n_obs_steps"], SMOKE["horizon"], SMOKE["image_size"], SMOKE["num_points"]
    return TensorDict(
        {
            keys.RGB_KEY: torch.randint(0, 256, (BATCH, to, 3, s, s), dtype=torch.uint8, generator=g),
            keys.POINT_CLOUD_KEY: torch.rand(BATCH, to, n, 3, generator=g) * 0.4 - 0.2,
            keys.PROPRIO_KEY: torch.rand(BATCH, to, DP, generator=g) * 2 - 1,
            keys.ACTION_KEY: torch.rand(BATCH, t, DA, generator=g) * 0.5,
            keys.ACTION_PAD_KEY: torch.tensor([[False] * t, [False] * (t - 2) + [True] * 2]),
        },
        batch_size=[BATCH],
    )


def _stats() -> dict:
    return {
        keys.ACTION_KEY: {"min": torch.zeros(DA), "max": torch.full((DA,), 0.5)},
        keys.PROPRIO_KEY: {"min": -torch.ones(DP), "max": torch.ones(DP)},
        keys.POINT_CLOUD_KEY: {"min": torch.full((3,), -0.2), "max": torch.full((3,), 0.2)},
    }


def compute(model: str) -> dict[str, object]:
    """The reference numbers of ``model``: ``{"loss": float, "action_pred": [...], ...}``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(SEED)
        policy = make_policy(model, action_dim=DA, proprio_dim=DP, **SMOKE)
        policy.set_normalization(_stats())
        batch = _batch()
        torch.manual_seed(SEED + 1)
        loss = DiffusionLoss(policy.train())(batch.clone())["loss_diffusion"]
        torch.manual_seed(SEED + 2)
        out = policy.eval()(batch.clone().exclude(keys.ACTION_KEY, keys.ACTION_PAD_KEY))
    finally:
        torch.set_num_threads(threads)
    return {
        "loss": loss.item(),
        "action_pred": out[keys.ACTION_PRED_KEY].tolist(),
        "action_chunk": out[keys.ACTION_CHUNK_KEY].tolist(),
    }


def regenerate() -> None:
    from dipole_trl.atomic import write_text_atomic

    data = {"seed": SEED, "config": {**SMOKE, "down_dims": list(SMOKE["down_dims"])}}
    data["models"] = {model: compute(model) for model in MODELS}
    ARTIFACT.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(ARTIFACT, json.dumps(data, indent=1) + "\n")


@pytest.fixture(scope="module")
def stored() -> dict:
    if not ARTIFACT.exists():
        pytest.fail(f"{ARTIFACT} is missing; regenerate it (see this module's docstring)")
    return json.loads(ARTIFACT.read_text())


@pytest.mark.parametrize("model", MODELS)
def test_outputs_match_the_stored_reference(model, stored):
    assert stored["seed"] == SEED and stored["config"]["down_dims"] == list(SMOKE["down_dims"])
    ref = stored["models"][model]
    got = compute(model)
    torch.testing.assert_close(
        torch.tensor(got["loss"]), torch.tensor(ref["loss"]), rtol=RTOL, atol=ATOL
    )
    for name in ("action_pred", "action_chunk"):
        torch.testing.assert_close(
            torch.tensor(got[name]), torch.tensor(ref[name]), rtol=RTOL, atol=ATOL, msg=name
        )


def test_reference_is_sensitive():
    """A 1 % change of one weight tensor moves the chunk well past the tolerance."""
    ref = compute("pc_dp3")
    torch.manual_seed(SEED)
    policy = make_policy("pc_dp3", action_dim=DA, proprio_dim=DP, **SMOKE)
    policy.set_normalization(_stats())
    with torch.no_grad():
        next(policy.unet.parameters()).mul_(1.01)
    torch.manual_seed(SEED + 2)
    out = policy.eval()(_batch().exclude(keys.ACTION_KEY, keys.ACTION_PAD_KEY))
    diff = (out[keys.ACTION_PRED_KEY] - torch.tensor(ref["action_pred"])).abs().max()
    assert diff > 10 * ATOL


if __name__ == "__main__":
    if sys.argv[1:] != ["--regenerate"]:
        raise SystemExit(f"usage: python {sys.argv[0]} --regenerate")
    regenerate()
    print(f"wrote {ARTIFACT}")
