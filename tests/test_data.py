"""Tests of dipole_trl.data: writer, on-disk buffer, windows, split, stats, crash safety."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from dipole_trl.data import DemonstrationWriter, load_demonstrations, read_metadata, split_episodes
from dipole_trl.data.buffer import DemonstrationBuffer
from dipole_trl.keys import (
    ACTION_KEY,
    ACTION_PAD_KEY,
    DEPTH_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    POINT_CLOUD_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)
from dipole_trl.transforms import DepthToPointCloud

H, W, N = 8, 10, 16
REPO = Path(__file__).resolve().parents[1]


def _make_episode(i: int, length: int) -> TensorDict:
    """Episode ``i``: every entry encodes (episode, step) so that rows can be traced."""
    t = torch.arange(length, dtype=torch.float32)
    code = 1000.0 * i + t
    g = torch.Generator().manual_seed(i)
    extr = torch.eye(4).expand(length, 4, 4).clone()
    extr[:, 0, 3] = float(i)
    return TensorDict(
        {
            RGB_KEY: ((i * 7 + t.long()) % 256)
            .to(torch.uint8)[:, None, None, None]
            .expand(length, 3, H, W)
            .clone(),
            DEPTH_KEY: (1.0 + t / 100)[:, None, None].expand(length, H, W).clone(),
            INTRINSICS_KEY: torch.tensor([[5.0, 0, 4.5], [0, 5.0, 3.5], [0, 0, 1]])
            .expand(length, 3, 3)
            .clone(),
            EXTRINSICS_KEY: extr,
            POINT_CLOUD_KEY: torch.randn(length, N, 3, generator=g),
            PROPRIO_KEY: torch.stack([code, -code, t], -1),
            ACTION_KEY: torch.stack([code, 0.5 * code], -1),
        },
        [length],
    )


LENGTHS = [7, 12, 5]


def _write(root, lengths=LENGTHS, **kw):
    with DemonstrationWriter(root, metadata={"task": "unit"}, capacity=200, **kw) as w:
        for i, length in enumerate(lengths):
            w.add_episode(_make_episode(i, length), info={"seed": i})
    return root


# ------------------------------------------------------------------ writing / reading
def test_round_trip_and_metadata(tmp_path):
    root = _write(tmp_path / "ds")
    meta = read_metadata(root)
    assert meta["num_episodes"] == 3 and meta["num_steps"] == sum(LENGTHS)
    assert meta["episode_lengths"] == LENGTHS and meta["episode_ends"] == [7, 19, 24]
    assert meta["keys"]["observation.rgb"] == {
        "key": ["observation", "rgb"],
        "shape": [3, H, W],
        "dtype": "uint8",
    }
    assert meta["keys"]["action"]["shape"] == [2]
    assert meta["episodes"][1]["camera"]["extrinsics"][0][3] == 1.0
    assert meta["episodes"][2]["info"] == {"seed": 2}
    assert meta["info"] == {"task": "unit"} and "torchrl" in meta["provenance"]
    rb = load_demonstrations(root, horizon=4, n_obs_steps=2)
    for i, length in enumerate(LENGTHS):
        ep = rb.episode(i)
        ref = _make_episode(i, length)
        assert ep.batch_size == (length,)
        for key in ref.keys(True, True):
            assert torch.equal(ep[key], ref[key]), key
    assert len(rb) == sum(LENGTHS)


def test_normalizer_stats_are_per_channel_min_max(tmp_path):
    root = _write(tmp_path / "ds")
    rb = load_demonstrations(root, horizon=2)
    stats = rb.normalizer_stats()
    every = torch.cat([_make_episode(i, n) for i, n in enumerate(LENGTHS)])
    for key in (ACTION_KEY, PROPRIO_KEY):
        assert torch.equal(stats[key]["min"], every[key].amin(0))
        assert torch.equal(stats[key]["max"], every[key].amax(0))
    pc = every[POINT_CLOUD_KEY].reshape(-1, 3)
    assert torch.equal(stats[POINT_CLOUD_KEY]["min"], pc.amin(0))
    # recomputed over a split: only that split's episodes
    sub = DemonstrationBuffer(root, horizon=2, episodes=[2])
    again = sub.normalizer_stats(recompute=True)
    assert again[ACTION_KEY]["min"].tolist() == [2000.0, 1000.0]
    assert again[ACTION_KEY]["max"].tolist() == [2004.0, 1002.0]
    # by default too: a buffer of some episodes gets their ranges, not the dataset's
    assert sub.normalizer_stats()[ACTION_KEY]["min"].tolist() == [2000.0, 1000.0]
    assert stats[ACTION_KEY]["min"].tolist() != [2000.0, 1000.0]
    # and the episodes trained on can be named (every DDP rank's shards together)
    union = sub.normalizer_stats(episodes=range(len(LENGTHS)))
    assert torch.equal(union[ACTION_KEY]["min"], stats[ACTION_KEY]["min"])


def test_bad_episodes_are_refused_naming_key_and_episode(tmp_path):
    w = DemonstrationWriter(tmp_path / "ds")
    w.add_episode(_make_episode(0, 4))
    bad = _make_episode(1, 4)
    bad[RGB_KEY] = bad[RGB_KEY].float()
    with pytest.raises(
        ValueError, match=r"episode 1: key \('observation', 'rgb'\).*expected uint8"
    ):
        w.add_episode(bad)
    bad = _make_episode(1, 4)
    bad[PROPRIO_KEY] = torch.zeros(4, 5)
    with pytest.raises(
        ValueError,
        match=r"episode 1: key \('observation', 'proprio'\): got float32 \[4, 5\], expected float32 \[4, 3\]",
    ):
        w.add_episode(bad)
    bad = _make_episode(1, 4)
    bad[ACTION_KEY][2, 1] = float("nan")
    with pytest.raises(ValueError, match="episode 1: key 'action' is not finite at step 2"):
        w.add_episode(bad)
    with pytest.raises(KeyError, match="episode 1: missing key"):
        w.add_episode(_make_episode(1, 4).exclude(ACTION_KEY))
    with pytest.raises(KeyError, match="extra"):
        w.add_episode(_make_episode(1, 4).set("extra", torch.zeros(4)))
    assert w.num_episodes == 1  # nothing of the refused episodes was committed
    w.close()


def test_one_writer_at_a_time_and_metadata_contradiction(tmp_path):
    w = DemonstrationWriter(tmp_path / "ds", metadata={"task": "a"})
    with pytest.raises(RuntimeError, match="another DemonstrationWriter"):
        DemonstrationWriter(tmp_path / "ds")
    w.close()
    with pytest.raises(ValueError, match="'task': stored 'a', given 'b'"):
        DemonstrationWriter(tmp_path / "ds", metadata={"task": "b"})
    w = DemonstrationWriter(tmp_path / "ds", metadata={"task": "a", "seed": 3})
    assert w.metadata["info"] == {"task": "a", "seed": 3}
    w.close()


def _write_benchmark(root, task, version, level=None):
    metadata = {"task": task, "benchmark_version": version, "level": level}
    with DemonstrationWriter(root, metadata=metadata, capacity=50) as w:
        w.add_episode(_make_episode(0, 6))
    return root


def test_a_dataset_of_another_benchmark_version_is_refused_naming_file_and_versions(tmp_path):
    from dipole_trl.envs import BENCHMARK_VERSION

    old = _write_benchmark(tmp_path / "old", "close_box", BENCHMARK_VERSION - 1)
    message = (
        rf"{old / 'metadata.json'}: benchmark_version {BENCHMARK_VERSION - 1} for task "
        rf"'close_box', expected {BENCHMARK_VERSION}"
    )
    with pytest.raises(ValueError, match=message):
        DemonstrationBuffer(old, horizon=2)
    with pytest.raises(ValueError, match="benchmark_version"):
        load_demonstrations(old, horizon=2, split="train", val_ratio=0.0)
    mw = _write_benchmark(tmp_path / "mw", "metaworld/box-close", 1)
    with pytest.raises(ValueError, match="expected 2"):
        DemonstrationBuffer(mw, horizon=2)
    # read anyway on request; the current version, and tasks of no benchmark, pass
    assert DemonstrationBuffer(old, horizon=2, check_version=False).num_episodes == 1
    current = _write_benchmark(tmp_path / "new", "close_box", BENCHMARK_VERSION)
    assert DemonstrationBuffer(current, horizon=2).num_episodes == 1
    other = _write_benchmark(tmp_path / "other", "someone_elses_task", 1)
    assert DemonstrationBuffer(other, horizon=2).num_episodes == 1
    # a level the last version left alone keeps its data (pick_soup L0 is version 4's);
    # the levels it changed do not
    l0 = _write_benchmark(tmp_path / "l0", "pick_soup", 4, level="L0")
    assert DemonstrationBuffer(l0, horizon=2).num_episodes == 1
    l1 = _write_benchmark(tmp_path / "l1", "pick_soup", 4, level="L1")
    with pytest.raises(ValueError, match="benchmark_version 4 for task 'pick_soup', expected 5"):
        DemonstrationBuffer(l1, horizon=2)


def test_capacity_is_enforced(tmp_path):
    w = DemonstrationWriter(tmp_path / "ds", capacity=10)
    w.add_episode(_make_episode(0, 6))
    with pytest.raises(RuntimeError, match="does not fit: 6 of 10 steps used"):
        w.add_episode(_make_episode(1, 6))
    w.close()


# ------------------------------------------------------------------ other processes
_READER = textwrap.dedent(
    """
    import json, sys, torch
    from tensordict import MemoryMappedTensor
    from dipole_trl.data import load_demonstrations
    from dipole_trl.keys import ACTION_KEY, RGB_KEY
    rb = load_demonstrations(sys.argv[1], horizon=4, n_obs_steps=2)
    store = rb.storage._storage
    print(json.dumps({
        "episodes": rb.num_episodes,
        "memmap": all(isinstance(v, MemoryMappedTensor) for v in store.values(True, True)),
        "file": store.get(RGB_KEY).filename,
        "action_sum": float(rb.storage.get(torch.arange(len(rb)))[ACTION_KEY].sum()),
    }))
    """
)


def test_reopen_in_another_process_maps_the_same_files(tmp_path):
    root = _write(tmp_path / "ds")
    out = subprocess.run(
        [sys.executable, "-c", _READER, str(root)], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    every = torch.cat([_make_episode(i, n) for i, n in enumerate(LENGTHS)])
    assert got["episodes"] == 3 and got["memmap"]
    assert Path(got["file"]).resolve().is_relative_to(Path(root).resolve())
    assert got["action_sum"] == pytest.approx(float(every[ACTION_KEY].sum()))


_KILLED_WRITER = textwrap.dedent(
    """
    import os, signal, sys, torch
    from test_data import _make_episode  # run from tests/: python -c puts the cwd on the path
    from dipole_trl.data import DemonstrationWriter
    from dipole_trl.data import writer as wmod
    root, mode = sys.argv[1], sys.argv[2]
    w = DemonstrationWriter(root, capacity=200)
    kill_at = 0 if mode == "first" else 2
    if mode in ("rows", "first"):
        real = wmod.DemonstrationWriter._write_rows
        def half_then_die(self, start, data):
            if self.num_episodes == kill_at:
                real(self, start, data[: data.shape[0] // 2])
                os.kill(os.getpid(), signal.SIGKILL)
            real(self, start, data)
        wmod.DemonstrationWriter._write_rows = half_then_die
    else:
        real = wmod.DemonstrationWriter._commit
        def die_before_commit(self, *args):
            if self.num_episodes == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            real(self, *args)
        wmod.DemonstrationWriter._commit = die_before_commit
    for i in range(w.num_episodes, 5):
        w.add_episode(_make_episode(i, 6 + i))
    """
)


@pytest.mark.parametrize("mode", ["rows", "commit", "first"])
def test_killed_writer_leaves_a_valid_dataset_and_resumes(tmp_path, mode):
    root = tmp_path / "ds"
    proc = subprocess.run(
        [sys.executable, "-c", _KILLED_WRITER, str(root), mode],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO / "tests",
    )
    assert proc.returncode == -9, proc.stderr  # SIGKILL
    committed = 0 if mode == "first" else 2
    meta = read_metadata(root)
    assert meta["num_episodes"] == committed
    if committed:
        rb = load_demonstrations(root, horizon=2)
        assert len(rb) == sum(6 + i for i in range(committed))
        for i in range(committed):
            assert torch.equal(rb.episode(i)[ACTION_KEY], _make_episode(i, 6 + i)[ACTION_KEY])
    # the restarted generator resumes where the dataset ends
    with DemonstrationWriter(root, capacity=200) as w:
        assert w.num_episodes == committed
        for i in range(w.num_episodes, 5):
            w.add_episode(_make_episode(i, 6 + i))
    rb = load_demonstrations(root, horizon=2)
    assert rb.num_episodes == 5 and rb.episode_ends == [6, 13, 21, 30, 40]
    for i in range(5):
        ref = _make_episode(i, 6 + i)
        got = rb.episode(i)
        for key in ref.keys(True, True):
            assert torch.equal(got[key], ref[key]), (i, key)


# ------------------------------------------------------------------ windows
def _scalar_episodes(root, lengths):
    """Episodes whose action / proprio are ``100 * episode + step`` (1 channel)."""
    with DemonstrationWriter(root) as w:
        for i, length in enumerate(lengths):
            code = 100.0 * i + torch.arange(length, dtype=torch.float32)
            w.add_episode(
                TensorDict({ACTION_KEY: code[:, None], PROPRIO_KEY: code[:, None]}, [length])
            )
    return root


def test_window_padding_matches_diffusion_policy(tmp_path):
    root = _scalar_episodes(tmp_path / "ds", [5, 3])
    rb = load_demonstrations(root, horizon=4, n_obs_steps=2, n_action_steps=2)
    # pad_before = 1, pad_after = 1; starts -1 .. L - T + 1; hand-written windows:
    expected = [
        # (obs history, action chunk, pad mask)
        ([0, 0], [0, 0, 1, 2], [1, 0, 0, 0]),
        ([0, 1], [0, 1, 2, 3], [0, 0, 0, 0]),
        ([1, 2], [1, 2, 3, 4], [0, 0, 0, 0]),
        ([2, 3], [2, 3, 4, 4], [0, 0, 0, 1]),
        # episode 1 (length 3 < horizon): padded on both sides, never reads episode 0
        ([100, 100], [100, 100, 101, 102], [1, 0, 0, 0]),
        ([100, 101], [100, 101, 102, 102], [0, 0, 0, 1]),
    ]
    assert len(rb.sampler) == len(expected)
    batch = rb.sample(len(expected))  # one epoch without replacement: every window once
    got = sorted(
        (o.flatten().tolist(), a.flatten().tolist(), p.int().tolist())
        for o, a, p in zip(
            batch[PROPRIO_KEY], batch[ACTION_KEY], batch[ACTION_PAD_KEY], strict=True
        )
    )
    want = sorted(([float(x) for x in o], [float(x) for x in a], p) for o, a, p in expected)
    assert got == want
    assert batch[PROPRIO_KEY].shape == (6, 2, 1) and batch[ACTION_KEY].shape == (6, 4, 1)
    assert batch[ACTION_PAD_KEY].dtype == torch.bool


def test_default_windows_make_every_step_a_current_step(tmp_path):
    root = _scalar_episodes(tmp_path / "ds", [6])
    rb = load_demonstrations(root, horizon=4, n_obs_steps=2)  # n_action_steps = T - To + 1 = 3
    batch = rb.sample(len(rb.sampler))
    current = sorted(batch[PROPRIO_KEY][:, -1, 0].tolist())
    assert current == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]


def test_sampling_is_seeded_and_prefetch_gives_the_same_batches(tmp_path):
    root = _write(tmp_path / "ds")
    a = load_demonstrations(root, horizon=4, n_obs_steps=2, batch_size=8, seed=5)
    b = load_demonstrations(root, horizon=4, n_obs_steps=2, batch_size=8, seed=5, prefetch=2)
    for _ in range(3):
        sa, sb = a.sample(), b.sample()
        assert torch.equal(sa[ACTION_KEY], sb[ACTION_KEY])
        assert torch.equal(sa[RGB_KEY], sb[RGB_KEY])
    assert sa[RGB_KEY].shape == (8, 2, 3, H, W) and sa[RGB_KEY].dtype == torch.uint8
    assert sa[POINT_CLOUD_KEY].shape == (8, 2, N, 3) and sa[EXTRINSICS_KEY].shape == (8, 2, 4, 4)
    assert sa[ACTION_KEY].shape == (8, 4, 2)


def test_prefetch_resumes_exactly_from_the_batches_returned(tmp_path):
    import time

    root = _write(tmp_path / "ds")
    kwargs = dict(horizon=4, n_obs_steps=2, batch_size=8, seed=5)
    plain = load_demonstrations(root, **kwargs)
    expected = [plain.sample()[ACTION_KEY] for _ in range(7)]
    first = load_demonstrations(root, prefetch=2, **kwargs)
    for k in range(3):
        assert torch.equal(first.sample()[ACTION_KEY], expected[k])
    deadline = time.monotonic() + 10
    while not first._prefetcher.full and time.monotonic() < deadline:
        time.sleep(0.01)
    state, live = first.state_dict(), first.sampler.state_dict()
    # the sampler itself has drawn the two queued batches: saving it would skip them
    assert (live["cursor"], live["perm"].tolist()) != (state["cursor"], state["perm"].tolist())
    for prefetch in (2, None):  # a prefetching or a plain buffer continues the stream
        resumed = load_demonstrations(root, prefetch=prefetch, **kwargs)
        resumed.load_state_dict(state)
        for k in range(3, 7):
            assert torch.equal(resumed.sample()[ACTION_KEY], expected[k]), (prefetch, k)
        resumed.shutdown()
    # loading into a running prefetcher drops what it had prepared
    first.load_state_dict(state)
    assert torch.equal(first.sample()[ACTION_KEY], expected[3])
    first.shutdown()


def test_prefetched_batches_are_pinned_only_for_cuda(tmp_path):
    root = _write(tmp_path / "ds")
    kwargs = dict(horizon=4, n_obs_steps=2, batch_size=8, seed=5)
    cpu = load_demonstrations(root, prefetch=1, device="cpu", **kwargs)
    assert not cpu.pin_prefetched
    batch = cpu.sample()
    assert batch.device in (None, torch.device("cpu")) and not batch[RGB_KEY].is_pinned()
    cpu.shutdown()
    assert load_demonstrations(root, prefetch=1, device="cuda", **kwargs).pin_prefetched
    assert not load_demonstrations(root, device="cuda", **kwargs).pin_prefetched
    with pytest.raises(ValueError, match="batch_size"):
        load_demonstrations(root, horizon=4, prefetch=1)
    if not torch.cuda.is_available():
        pytest.skip("pinned memory and the asynchronous copy need a CUDA device")
    gpu = load_demonstrations(root, prefetch=1, device="cuda", **kwargs)
    reference = load_demonstrations(root, **kwargs).sample()
    batch = gpu.sample()
    assert batch[ACTION_KEY].is_cuda
    assert torch.equal(batch[ACTION_KEY].cpu(), reference[ACTION_KEY])
    assert gpu._prefetcher.get()[0][ACTION_KEY].is_pinned()  # the next one, pinned in the thread
    gpu.shutdown()


def test_windows_never_cross_episodes(tmp_path):
    root = _write(tmp_path / "ds")
    rb = load_demonstrations(
        root, horizon=8, n_obs_steps=3, batch_size=64, seed=0, with_replacement=True
    )
    s = rb.sample()
    episode_of = lambda x: torch.div(x, 1000, rounding_mode="floor")  # noqa: E731
    act_ep = episode_of(s[ACTION_KEY][..., 0])
    obs_ep = episode_of(s[PROPRIO_KEY][..., 0])
    assert (act_ep == act_ep[:, :1]).all() and (obs_ep == act_ep[:, :1]).all()


def test_train_val_split_by_episode(tmp_path):
    root = _scalar_episodes(tmp_path / "ds", [6] * 10)
    train_ids, val_ids = split_episodes(10, 0.2, seed=1)
    assert len(val_ids) == 2 and sorted(train_ids + val_ids) == list(range(10))
    train = load_demonstrations(
        root, horizon=4, n_obs_steps=2, split="train", val_ratio=0.2, split_seed=1
    )
    val = load_demonstrations(
        root, horizon=4, n_obs_steps=2, split="val", val_ratio=0.2, split_seed=1
    )
    assert train.episodes == train_ids and val.episodes == val_ids
    seen = lambda rb: set((rb.sample(len(rb.sampler))[ACTION_KEY] // 100).flatten().int().tolist())  # noqa: E731
    assert seen(train) == set(train_ids) and seen(val) == set(val_ids)
    with pytest.raises(ValueError, match="no episode"):
        load_demonstrations(root, horizon=4, split="val", val_ratio=0.0)


def test_transform_on_sampled_history(tmp_path):
    root = _write(tmp_path / "ds")
    rb = load_demonstrations(
        root,
        horizon=4,
        n_obs_steps=2,
        batch_size=4,
        seed=0,
        transform=DepthToPointCloud(32, out_key=("observation", "pc_from_depth"), seed=0),
    )
    s = rb.sample()
    pc = s["observation", "pc_from_depth"]
    assert pc.shape == (4, 2, 32, 3)
    # depth 1 + t/100 seen along -z by a camera at x = episode id: all points at z = -depth
    assert torch.allclose(pc[..., 2], -s[DEPTH_KEY].amax((-1, -2))[..., None].expand(4, 2, 32))


def test_samples_and_stats_feed_the_policy_and_loss(tmp_path):
    """Contract with dipole_trl.make_policy / DiffusionLoss: a sample trains as it is."""
    dipole_trl = pytest.importorskip("dipole_trl")
    make_policy = getattr(dipole_trl, "make_policy", None)
    loss_cls = getattr(dipole_trl, "DiffusionLoss", None)
    if make_policy is None or loss_cls is None:
        pytest.skip("policy not available")
    root = tmp_path / "ds"
    with DemonstrationWriter(root) as w:
        for _ in range(3):
            w.add_episode(
                TensorDict(
                    {
                        RGB_KEY: torch.randint(0, 256, (12, 3, 32, 32), dtype=torch.uint8),
                        POINT_CLOUD_KEY: torch.randn(12, 64, 3),
                        PROPRIO_KEY: torch.randn(12, 4),
                        ACTION_KEY: torch.randn(12, 2) * 3,
                    },
                    [12],
                )
            )
    rb = load_demonstrations(root, horizon=8, n_obs_steps=3, n_action_steps=4, batch_size=4, seed=0)
    policy = make_policy(
        "dipole",
        action_dim=2,
        proprio_dim=4,
        image_size=32,
        num_points=64,
        down_dims=(16, 32, 64),
        n_obs_steps=3,
        horizon=8,
        n_action_steps=4,
    )
    policy.set_normalization(rb.normalizer_stats())
    out = loss_cls(policy)(rb.sample())
    assert torch.isfinite(out["loss_diffusion"])
    out["loss_diffusion"].backward()


# ------------------------------------------------------------------ damaged datasets
def test_every_non_finite_float_key_is_refused_when_written_depth_may_be_nan(tmp_path):
    w = DemonstrationWriter(tmp_path / "ds")
    for key in (POINT_CLOUD_KEY, EXTRINSICS_KEY, PROPRIO_KEY):
        bad = _make_episode(0, 6)
        bad[key][3] = float("inf") if key == EXTRINSICS_KEY else float("nan")
        with pytest.raises(ValueError, match=rf"episode 0: key {key!r}".replace("(", r"\(").replace(")", r"\)") + " is not finite at step 3 of 6"):
            w.add_episode(bad)
    holes = _make_episode(0, 6)
    holes[DEPTH_KEY][:, 0, 0] = float("nan")  # a camera without a reading there
    assert w.add_episode(holes) == 0
    w.close()


def test_non_finite_data_is_refused_when_opened_naming_key_and_episode(tmp_path):
    """A dataset written without the check (an older writer): refused at open, not trained on."""
    import numpy as np

    root = _write(tmp_path / "ds")
    meta = read_metadata(root)
    rows = np.memmap(root / "storage" / "action.memmap", np.float32, "r+", shape=(200, 2))
    rows[13, 1] = np.nan  # episode 1 (steps 7..18)
    rows.flush()
    # the record stays finite: only reading the data finds it (a subset of episodes)
    with pytest.raises(ValueError, match=r"key 'action' is not finite .* step 13 \(episode 1\)"):
        DemonstrationBuffer(root, horizon=2, episodes=[1, 2]).normalizer_stats()
    # the writer's statistics see every value: NaN there refuses the whole dataset at open
    meta["normalizer"]["action"]["min"][1] = float("nan")
    (root / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"metadata.json: normalizer.action.min\[1\] is nan"):
        load_demonstrations(root, horizon=2)


@pytest.mark.parametrize("name", ["action.memmap", "observation/rgb.memmap"])
def test_truncated_memmap_is_refused_naming_sizes_and_never_grown(tmp_path, name):
    root = _write(tmp_path / "ds")
    path = root / "storage" / name
    expected = path.stat().st_size
    os.truncate(path, 100)
    message = rf"{name}: {expected} bytes expected .*found 100"
    with pytest.raises(ValueError, match=message):
        load_demonstrations(root, horizon=2)
    with pytest.raises(ValueError, match=message):  # nor does a resumed writer grow it
        DemonstrationWriter(root)
    assert path.stat().st_size == 100  # the reader never wrote to the dataset
    path.unlink()
    with pytest.raises(ValueError, match=rf"{name}: missing"):
        load_demonstrations(root, horizon=2)


def test_episode_ends_past_the_stored_steps_are_refused(tmp_path):
    root = _write(tmp_path / "ds")
    meta = read_metadata(root)
    meta["episode_ends"][-1] += 50
    meta["episode_lengths"][-1] += 50
    (root / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="metadata.json: episode_ends end at step 74, num_steps is 24"):
        load_demonstrations(root, horizon=2)
    meta["num_steps"] = 500
    (root / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="num_steps 500, expected 0 <= num_steps <= capacity 200"):
        load_demonstrations(root, horizon=2)
    (root / "metadata.json").write_text("{")
    with pytest.raises(ValueError, match="metadata.json: not valid JSON"):
        load_demonstrations(root, horizon=2)


def test_reader_maps_the_files_read_only(tmp_path):
    root = _write(tmp_path / "ds")
    before = (root / "storage" / "action.memmap").read_bytes()
    rb = load_demonstrations(root, horizon=2)
    rb.storage._storage.get(ACTION_KEY)[0] = -1.0  # copy-on-write: the file keeps its bytes
    assert (root / "storage" / "action.memmap").read_bytes() == before


_RANDOM_KILLS = textwrap.dedent(
    """
    import json, os, random, shutil, signal, sys, time
    from test_data import _make_episode  # run from tests/: python -c puts the cwd on the path
    from dipole_trl.data import DemonstrationWriter, load_demonstrations
    base, trials = sys.argv[1], int(sys.argv[2])
    rng = random.Random(0)
    report = []
    for trial in range(trials):
        root = os.path.join(base, f"ds{trial}")
        pid = os.fork()
        if pid == 0:  # the writer: episodes until killed
            try:
                with DemonstrationWriter(root, capacity=4000) as w:
                    for i in range(200):
                        w.add_episode(_make_episode(i % 7, 6 + i % 5))
            finally:
                os._exit(0)
        time.sleep(rng.uniform(0.0, 0.4))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        try:  # the committed episodes read back, and a restarted writer continues
            with DemonstrationWriter(root, capacity=4000) as w:
                committed = w.num_episodes
                w.add_episode(_make_episode(committed % 7, 6 + committed % 5))
            rb = load_demonstrations(root, horizon=2)
            ok = rb.num_episodes == committed + 1 and all(
                bool((rb.episode(i)["action"] == _make_episode(i % 7, 6 + i % 5)["action"]).all())
                for i in range(rb.num_episodes)
            )
            report.append({"committed": committed, "ok": ok})
        except Exception as err:
            report.append({"error": repr(err)})
        shutil.rmtree(root, ignore_errors=True)
    print(json.dumps(report))
    """
)


def test_writer_killed_at_random_points_never_loses_committed_episodes(tmp_path):
    """SIGKILL at random moments of a stream of commits, every file of a commit included."""
    trials = 40
    proc = subprocess.run(
        [sys.executable, "-c", _RANDOM_KILLS, str(tmp_path), str(trials)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO / "tests",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    errors = [r for r in report if "error" in r or not r["ok"]]
    assert not errors, errors
    # the kills landed before, during and well after the first commits
    committed = [r["committed"] for r in report]
    assert min(committed) == 0 and max(committed) >= 5 and len(set(committed)) >= 5, committed


def test_a_restarted_writer_removes_the_temporaries_of_a_killed_one(tmp_path):
    root = _write(tmp_path / "ds")
    (root / ".metadata.json.k1ll3d.tmp").write_text("{")
    (root / "storage" / ".storage_metadata.json.k1ll3d.tmp").write_text("{")
    DemonstrationWriter(root).close()
    assert not list(root.rglob("*.tmp"))


@pytest.mark.parametrize("module", ["storage", "buffer", "prefetch"])
def test_docstring_examples_run(module):
    import doctest
    import importlib

    mod = importlib.import_module(f"dipole_trl.data.{module}")
    failed, attempted = doctest.testmod(mod)
    assert attempted > 0 and failed == 0


def test_a_prefetch_error_is_raised_by_get_and_ends_the_stream():
    from dipole_trl.data.prefetch import Prefetcher

    def draw():
        raise OSError("disk gone")

    p = Prefetcher(draw, 2)
    with pytest.raises(OSError, match="disk gone"):
        p.get()
    assert p.stopped


def test_stored_demonstrations_carry_trajectory_markers_for_a_stock_slice_sampler(tmp_path):
    from torchrl.data import LazyMemmapStorage, SliceSampler, TensorDictReplayBuffer

    root = _write(tmp_path / "ds")
    storage = LazyMemmapStorage(200, scratch_dir=root / "storage", existsok=True)
    storage.loads(root / "storage")
    for sampler in (  # by episode ids (the default) and by done flags
        SliceSampler(slice_len=4),
        SliceSampler(slice_len=4, traj_key=None, end_key=("next", "done")),
    ):
        rb = TensorDictReplayBuffer(storage=storage, sampler=sampler, batch_size=40)
        batch = rb.sample().reshape(10, 4)
        episode = batch["episode"]
        step = batch["step_count"].squeeze(-1)
        assert (episode == episode[:, :1]).all(), "a slice crosses an episode boundary"
        assert (step.diff(dim=1) == 1).all()
        # the rows are the episode's own: the action encodes (episode, step)
        assert torch.equal(batch[ACTION_KEY][..., 0], 1000.0 * episode + step)
    meta = read_metadata(root)
    assert {"episode", "next.done", "step_count"} <= set(meta["keys"])


def test_the_window_pieces_stay_importable_from_the_buffer_module():
    from dipole_trl.data import buffer, windows

    assert buffer.WindowSampler is windows.WindowSampler
    assert buffer.WindowStorage is windows.WindowStorage
