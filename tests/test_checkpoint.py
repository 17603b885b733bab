import random

import numpy as np
import pytest
import torch
from _policy_utils import SMALL, make_obs

from dipole_trl import EMA, PolicyConfig, keys
from dipole_trl.checkpoint import (
    CheckpointError,
    build_policy,
    get_rng_state,
    load_checkpoint,
    load_policy,
    save_checkpoint,
    set_rng_state,
)


def _spec():
    return PolicyConfig.for_model("pc_dp3", **SMALL).to_dict()


def test_round_trip_rebuilds_the_policy_with_ema_weights(tmp_path):
    policy = build_policy(_spec())
    ema = EMA(policy)
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(1.0)
    ema.update(policy)  # decay 0: EMA == shifted policy
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(1.0)
    path = save_checkpoint(
        tmp_path / "c.pt",
        {"policy": _spec(), "model": policy.state_dict(), "ema": ema.state_dict(), "step": 3},
    )
    assert path.exists() and not list(tmp_path.glob(".*.tmp"))
    restored = load_policy(path)
    assert not restored.training
    for a, b in zip(restored.parameters(), ema.module.parameters()):
        assert torch.equal(a, b)
    raw = load_policy(path, ema=False)
    for a, b in zip(raw.parameters(), policy.parameters()):
        assert torch.equal(a, b)
    torch.manual_seed(0)
    out = restored(make_obs((2,)))[keys.ACTION_CHUNK_KEY]
    assert out.shape == (2, 4, 9) and torch.isfinite(out).all()


def test_rng_state_round_trip(tmp_path):
    torch.manual_seed(1), np.random.seed(1), random.seed(1)
    state = get_rng_state()
    expected = (torch.rand(3), np.random.rand(3), random.random())
    save_checkpoint(tmp_path / "r.pt", {"rng": state})
    torch.manual_seed(9), np.random.seed(9), random.seed(9)
    set_rng_state(load_checkpoint(tmp_path / "r.pt")["rng"])
    assert torch.equal(torch.rand(3), expected[0])
    assert np.array_equal(np.random.rand(3), expected[1]) and random.random() == expected[2]


def test_corrupt_partial_and_foreign_files_are_refused(tmp_path):
    path = save_checkpoint(
        tmp_path / "c.pt", {"policy": _spec(), "model": build_policy(_spec()).state_dict()}
    )
    data = path.read_bytes()
    (tmp_path / "partial.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="partial.pt is corrupt or partial"):
        load_checkpoint(tmp_path / "partial.pt")
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="corrupt or partial"):
        load_checkpoint(tmp_path / "garbage.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="is not a dipole_trl checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_mismatched_checkpoint_is_refused(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"policy": _spec()})
    other = PolicyConfig.for_model("dipole", **SMALL).to_dict()
    with pytest.raises(
        CheckpointError,
        match="does not match this run: 'policy' is .*pc_dp3.* in the checkpoint and .*'dipole'",
    ):
        load_checkpoint(path, expect={"policy": other})
    assert load_checkpoint(path, expect={"policy": _spec()})["policy"]["model"] == "pc_dp3"


def test_a_version_1_checkpoint_loads_with_its_policy_converted(tmp_path):
    """The format before PolicyConfig: make_policy arguments, every option whatever the model."""
    policy = build_policy(_spec())
    v1_spec = {
        "name": "pc_dp3",
        "action_dim": 9,
        "proprio_dim": 9,
        "overrides": {
            **{k: list(v) if isinstance(v, tuple) else v for k, v in SMALL.items()},
            "dropout_p": 0.2,
            "keep_one_modality": False,
            "point_feature_dim": None,
        },
    }
    torch.save(
        {
            "format": "dipole_trl.checkpoint",
            "version": 1,
            "policy": v1_spec,
            "model": policy.state_dict(),
        },
        tmp_path / "v1.pt",
    )
    state = load_checkpoint(tmp_path / "v1.pt")
    assert PolicyConfig.from_dict(state["policy"]) == PolicyConfig.for_model("pc_dp3", **SMALL)
    restored = load_policy(tmp_path / "v1.pt")
    for a, b in zip(restored.parameters(), policy.parameters()):
        assert torch.equal(a, b)
    torch.save({"format": "dipole_trl.checkpoint", "version": 7}, tmp_path / "v7.pt")
    with pytest.raises(
        CheckpointError, match=r"has version 7, this dipole_trl reads versions \[1, 2\]"
    ):
        load_checkpoint(tmp_path / "v7.pt")


def test_failed_write_keeps_the_previous_checkpoint(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"step": 1})

    class Unpicklable:
        def __reduce__(self):
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        save_checkpoint(path, {"step": 2, "bad": Unpicklable()})
    assert load_checkpoint(path)["step"] == 1
    assert not list(tmp_path.glob(".*.tmp"))


def test_build_policy_with_a_seed_repeats_its_weights_and_leaves_the_rng_alone():
    torch.manual_seed(0)
    state = torch.get_rng_state()
    a, b = build_policy(_spec(), seed=7), build_policy(_spec(), seed=7)
    assert torch.equal(torch.get_rng_state(), state)
    c = build_policy(_spec(), seed=8)
    pa, pb, pc = (torch.cat([p.flatten() for p in m.parameters()]) for m in (a, b, c))
    assert torch.equal(pa, pb) and not torch.equal(pa, pc)


def _resume_round_trip(tmp_path, map_location, device="cpu"):
    """Saves a training state, moves on, resumes it with ``map_location``; returns what
    torch's generator setters received and the draws after the resume against the saved ones."""
    from dipole_trl import make_lr_scheduler, make_optimizer
    from dipole_trl.checkpoint import restore_training_state, training_state
    from dipole_trl.data.buffer import WindowSampler

    def run_objects():
        policy = build_policy(_spec()).to(device)
        optimizer = make_optimizer(policy)
        scheduler = make_lr_scheduler(optimizer, num_training_steps=10, num_warmup_steps=2)
        sampler = WindowSampler([20, 40], horizon=4, seed=3)
        return policy, EMA(policy), optimizer, scheduler, sampler

    policy, ema, optimizer, scheduler, sampler = run_objects()
    sampler.sample(None, 5)  # mid-permutation: the sampler's cursor and perm matter
    torch.manual_seed(5)
    path = save_checkpoint(
        tmp_path / "step.pt",
        training_state(
            config=PolicyConfig.for_model("pc_dp3", **SMALL),
            policy=policy,
            ema=ema,
            optimizer=optimizer,
            scheduler=scheduler,
            step=7,
            sampler_state=sampler.state_dict(),
            rng=get_rng_state(),
        ),
    )
    expected = (torch.rand(3), sampler.sample(None, 4)[0])
    torch.manual_seed(99)
    policy, ema, optimizer, scheduler, sampler = run_objects()
    seen = []
    real_set_rng_state = torch.set_rng_state

    def spying_set_rng_state(state):
        seen.append(state)
        return real_set_rng_state(state)

    real_generator = sampler._generator

    class SpyingGenerator:  # torch.Generator's C methods cannot be patched on the class
        def set_state(self, state):
            seen.append(state)
            return real_generator.set_state(state)

        def __getattr__(self, name):
            return getattr(real_generator, name)

    sampler._generator = SpyingGenerator()
    try:
        torch.set_rng_state = spying_set_rng_state
        step = restore_training_state(
            path,
            config=PolicyConfig.for_model("pc_dp3", **SMALL),
            policy=policy,
            ema=ema,
            optimizer=optimizer,
            scheduler=scheduler,
            sampler=sampler,
            map_location=map_location,
        )
    finally:
        torch.set_rng_state = real_set_rng_state
        sampler._generator = real_generator
    resumed = (torch.rand(3), sampler.sample(None, 4)[0])
    return step, seen, expected, resumed, policy


@pytest.mark.parametrize("map_location", ["cpu", "meta", torch.device("meta")])
def test_resume_hands_torch_cpu_byte_states_whatever_the_map_location(tmp_path, map_location):
    # today's failure on CUDA: map_location="cuda" moved the RNG byte tensors to the GPU and
    # torch.set_rng_state / Generator.set_state refused them; "meta" reproduces it on a CPU
    step, seen, expected, resumed, _ = _resume_round_trip(tmp_path, map_location)
    assert step == 7 and len(seen) == 2
    for state in seen:
        assert state.device.type == "cpu" and state.dtype == torch.uint8
    assert torch.equal(resumed[0], expected[0]) and torch.equal(resumed[1], expected[1])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_resume_a_cpu_checkpoint_onto_cuda(tmp_path):
    step, seen, expected, resumed, policy = _resume_round_trip(tmp_path, "cuda", device="cuda")
    assert step == 7 and all(s.device.type == "cpu" for s in seen)
    assert torch.equal(resumed[0], expected[0]) and torch.equal(resumed[1], expected[1])
    assert all(p.device.type == "cuda" for p in policy.parameters())


def test_only_the_newest_periodic_checkpoints_are_kept(tmp_path):
    from dipole_trl.checkpoint import latest_checkpoint, prune_checkpoints

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    for step in (5000, 10000, 15000, 20000, 25000):
        save_checkpoint(run / "checkpoints" / f"step_{step:08d}.pt", {"step": step})
        prune_checkpoints(run, keep=3)  # as the training job calls it after each save
    save_checkpoint(run / "checkpoint.pt", {"step": 25000})  # the final one
    kept = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert kept == ["step_00015000.pt", "step_00020000.pt", "step_00025000.pt"]
    assert latest_checkpoint(run).name == "step_00025000.pt" and (run / "checkpoint.pt").exists()
    assert prune_checkpoints(run, keep=0) == [] and len(kept) == 3  # 0 keeps every one


def test_a_checkpoint_older_than_a_policy_field_resumes_with_its_default(tmp_path):
    """A field added since the checkpoint was written (e.g. ``rgb_pool``) is not in its
    stored policy: it takes the default the checkpoint's network was built with."""
    from dipole_trl import make_lr_scheduler, make_optimizer
    from dipole_trl.checkpoint import load_checkpoint, restore_training_state
    from dipole_trl.data.buffer import WindowSampler

    _resume_round_trip(tmp_path, "cpu")  # writes tmp_path / "step.pt" (pc_dp3)
    state = load_checkpoint(tmp_path / "step.pt")
    config = PolicyConfig.for_model("pc_dp3", **SMALL)

    def restore(stored_policy: dict) -> int:
        save_checkpoint(tmp_path / "older.pt", {**state, "policy": stored_policy})
        policy = build_policy(_spec())
        optimizer = make_optimizer(policy)
        return restore_training_state(
            tmp_path / "older.pt",
            config=config,
            policy=policy,
            ema=EMA(policy),
            optimizer=optimizer,
            scheduler=make_lr_scheduler(optimizer, num_training_steps=10, num_warmup_steps=2),
            sampler=WindowSampler([20, 40], horizon=4, seed=3),
        )

    older = {k: v for k, v in state["policy"].items() if k != "point_feature_dim"}  # 64
    assert restore(older) == 7
    with pytest.raises(CheckpointError, match="point_feature_dim is 32 in the checkpoint"):
        restore({**older, "point_feature_dim": 32})
