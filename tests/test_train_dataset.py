"""Training on your own data: import -> python -m dipole_trl.train --dataset -> validation -> runner.

The foreign datasets are written here by their formats' own libraries (a LeRobot v2.1
directory by pyarrow and PyAV, a robomimic file by h5py), never by dipole_trl's writer.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

h5py = pytest.importorskip("h5py")
pytest.importorskip("pyarrow")
pytest.importorskip("av")
pytest.importorskip("cv2")

from _import_utils import WORKSPACE, camera, floor_depth, frames  # noqa: E402
from _lerobot_v21 import episode_arrays, write_lerobot_v21  # noqa: E402

from dipole_trl.checkpoint import load_checkpoint, load_policy  # noqa: E402
from dipole_trl.configs.policy import ConfigError  # noqa: E402
from dipole_trl.data import DemonstrationWriter, read_metadata  # noqa: E402
from dipole_trl.data.importers import import_lerobot, import_robomimic  # noqa: E402
from dipole_trl.data.layout import DatasetLayout, min_episode_length, plan_episodes  # noqa: E402
from dipole_trl.deploy import PolicyRunner  # noqa: E402
from dipole_trl.keys import ACTION_KEY, POINT_CLOUD_KEY, PROPRIO_KEY, RGB_KEY  # noqa: E402
from dipole_trl.configs.run import preset_config  # noqa: E402
from dipole_trl.train.run_data import check_dataset, resolve_dataset  # noqa: E402
from dipole_trl.train import main, parse_config, train  # noqa: E402

S, N = 32, 64
MASKED_FIGURES = {
    "loss", "action_mse", "loss_rgb_masked", "action_mse_rgb_masked",
    "loss_point_cloud_masked", "action_mse_point_cloud_masked",
}  # fmt: skip


@pytest.fixture(scope="module")
def lerobot_dataset(tmp_path_factory):
    """A LeRobot v2.1 RGB-D directory (pyarrow + PyAV) and its import."""
    root = tmp_path_factory.mktemp("lerobot")
    src = write_lerobot_v21(root / "src", size=S)
    dst = root / "mine"
    import_lerobot(
        src, dst, camera_info=src / "cameras.json", image_size=S, num_points=N,
        workspace=WORKSPACE, progress=False,
    )  # fmt: skip
    return src, dst


def _robomimic(path, *, lengths=(9, 10, 11, 9, 12), depth=True):
    """robomimic's layout (h5py): upside-down images and depth, camera_info, mask/valid."""
    k, e = camera(S)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {}})
        for i, length in enumerate(lengths):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = length
            state, action = episode_arrays(i, length)
            g.create_dataset("actions", data=np.concatenate([action, action[:, :3]], -1))
            obs = g.create_group("obs")
            obs.create_dataset("agentview_image", data=frames(length, S, i)[:, ::-1])
            obs.create_dataset("robot0_eef_pos", data=state)
            obs.create_dataset("robot0_gripper_qpos", data=state[:, :2])
            if depth:
                d = np.repeat(floor_depth(k, e, S)[None, ::-1, :, None], length, 0)
                obs.create_dataset("agentview_depth", data=d)
                cams = {"agentview": {"intrinsics": k.tolist(), "extrinsics": e.tolist()}}
                g.attrs["camera_info"] = json.dumps(cams)
        mask = f.create_group("mask")
        mask.create_dataset("train", data=np.array([b"demo_0", b"demo_1", b"demo_3", b"demo_4"]))
        mask.create_dataset("valid", data=np.array([b"demo_2"]))
    return path


def _smoke(dataset, out, *extra):
    return ["--preset", "smoke", "--dataset", str(dataset), "--out", str(out), *extra]


# ---------------------------------------------------------------------- end to end
def test_lerobot_v21_import_train_validate_and_deploy(lerobot_dataset, tmp_path):
    src, dst = lerobot_dataset
    out = tmp_path / "run"
    report = main(_smoke(dst, out, "--model", "dipole", "--val-episodes", "1"))
    # sizes from the data: the smoke preset's 32 px / 64 points agree, the action / proprio
    # sizes are the LeRobot features'
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["policy"]["image_size"] == S and cfg["policy"]["num_points"] == N
    plan = cfg["episode_plan"]
    assert len(plan["val"]) == 1 and sorted(plan["train"] + plan["val"]) == [0, 1, 2, 3]
    # no simulator: no rows, the held-out figures at steps 5 and 10 (checkpoint_every 5)
    assert report["rows"] == [] and report["task"] is None and report["benchmark_version"] is None
    held_out = report["validation"]
    assert held_out["episodes"] == plan["val"] and held_out["windows"] > 0
    assert [h["step"] for h in held_out["history"]] == [5, 10]
    for entry in held_out["history"]:
        assert set(entry) == {"step"} | MASKED_FIGURES
        assert all(np.isfinite(v) and v > 0 for k, v in entry.items() if k != "step")
    assert (out / "validation.png").stat().st_size > 1000
    assert json.loads((out / "validation.json").read_text())["history"] == held_out["history"]
    assert "action_mse_point_cloud_masked" in (out / "results.md").read_text()
    # the scalars reached the logger too
    logged = {p.stem for p in (out / "logs").rglob("val/*.csv")}
    assert logged == MASKED_FIGURES

    # deploy: the checkpoint carries the dataset's camera; a raw RGB-D frame -> an action
    state = load_checkpoint(out / "checkpoint.pt")
    camera_info = state["extra"]["camera"]
    assert camera_info["convention"] == "opencv" and camera_info["workspace"] == [list(map(float, b)) for b in WORKSPACE]
    moved = tmp_path / "elsewhere"  # the runner needs no dataset on the robot
    dst.rename(moved)
    try:
        runner = PolicyRunner.from_checkpoint(out / "checkpoint.pt")
    finally:
        moved.rename(dst)
    assert runner.camera.convention == "opencv"
    k, e = camera(S)
    raw = {
        "rgb": frames(1, S, 3)[0],
        "depth": floor_depth(k, e, S),
        "intrinsics": k,
        "extrinsics": e,
        "proprio": np.zeros(3, np.float32),
    }
    actions = torch.stack([runner.act(raw) for _ in range(6)])
    assert actions.shape == (6, 4) and torch.isfinite(actions).all()


def test_robomimic_valid_split_is_the_held_out_set(tmp_path):
    src = _robomimic(tmp_path / "demo.hdf5")
    dst = tmp_path / "lift"
    import_robomimic(
        src, dst, cameras=["agentview"], proprio=("robot0_eef_pos", "robot0_gripper_qpos"),
        num_points=N, workspace=WORKSPACE, progress=False,
    )  # fmt: skip
    assert read_metadata(dst)["info"]["splits"]["valid"] == [2]
    report = main(_smoke(dst, tmp_path / "run", "--model", "pc_dp3"))
    held_out = report["validation"]
    assert held_out["episodes"] == [2] and "'valid' split" in held_out["plan"]["val_rule"]
    assert held_out["plan"]["train"] == [0, 1, 3, 4]
    # one model, no masking: the two figures only
    assert set(held_out["final"]) == {"step", "loss", "action_mse"}
    # deploy: robomimic's camera (OpenCV axes), a raw RGB-D frame -> a finite 7-d action
    runner = PolicyRunner.from_checkpoint(tmp_path / "run" / "checkpoint.pt")
    k, e = camera(S)
    raw = {
        "rgb": frames(1, S, 2)[0],
        "depth": floor_depth(k, e, S),
        "intrinsics": k,
        "extrinsics": e,
        "proprio": np.zeros(5, np.float32),  # eef_pos (3) + gripper_qpos (2)
    }
    actions = torch.stack([runner.act(raw) for _ in range(3)])
    assert actions.shape == (3, 7) and torch.isfinite(actions).all()


def _sim_zarr(path, *, action_dim=9, state_dim=9, lengths=(10, 11, 12)):
    """A DP3-style zarr store (the zarr library's own writer) of close_box's sizes."""
    zarr = pytest.importorskip("zarr")
    total = sum(lengths)
    rng = np.random.default_rng(0)
    root = zarr.open_group(str(path), mode="w")
    data, meta = root.create_group("data"), root.create_group("meta")
    arrays = {
        "img": rng.integers(0, 255, (total, S, S, 3), dtype=np.uint8),
        "point_cloud": rng.uniform(-0.3, 0.3, (total, N, 3)).astype(np.float32),
        "state": rng.normal(size=(total, state_dim)).astype(np.float32),
        "action": rng.normal(size=(total, action_dim)).astype(np.float32),
    }
    for name, value in arrays.items():
        data.create_array(name, data=value, chunks=(8, *value.shape[1:]))
    meta.create_array("episode_ends", data=np.cumsum(lengths).astype(np.int64))
    return path


def test_an_import_for_a_simulator_is_evaluated_there(tmp_path, capsys):
    """``--task`` on an importer marks the data as recorded in that task: its metadata says
    so, and training evaluates there (rows, no "no simulation evaluation" message)."""
    from dipole_trl.data.importers.zarr import main as import_zarr_main
    from dipole_trl.envs.make import TASKS, task_class
    from dipole_trl.train.run_data import simulator_of

    assert import_zarr_main([str(_sim_zarr(tmp_path / "box.zarr")), str(tmp_path / "box"), "--task", "close_box", "--no-progress"]) == 0
    info = read_metadata(tmp_path / "box")["info"]
    assert (info["task"], info["level"], info["benchmark_version"]) == ("close_box", "L0", TASKS["close_box"].LEVEL_SINCE["L0"])
    cfg = resolve_dataset(preset_config("smoke", dataset=str(tmp_path / "box"), val_episodes=1))
    assert simulator_of(cfg) == {"task": "close_box", "level": "L0", "variant": None}
    report = main(_smoke(tmp_path / "box", tmp_path / "run", "--model", "pc_dp3", "--val-episodes", "1"))
    assert report["task"] == "close_box" and len(report["rows"]) > 0
    assert all(r["trials"] > 0 for r in report["rows"]) and report["validation"]["history"]
    assert "no simulation evaluation" not in capsys.readouterr().out
    # the sizes are the task's (and the sims say what they are)
    for task in ("close_box", "pick_soup"):
        assert task_class(task).action_dim == 9 and task_class(task).proprio_dim == 9


def test_an_import_that_does_not_fit_its_simulator_is_refused(tmp_path):
    from dipole_trl.data.importers.episode import DatasetImportError
    from dipole_trl.data.importers.zarr import import_zarr

    # at import: robomimic's 7-d actions and 5-d proprio are not close_box's 9 / 9
    src = _robomimic(tmp_path / "demo.hdf5")
    with pytest.raises(DatasetImportError, match=r"--task close_box --level L0: the action of task 'close_box' has 9 dimensions .*, the data's has 7"):
        import_robomimic(src, tmp_path / "a", cameras=["agentview"], proprio=("robot0_eef_pos", "robot0_gripper_qpos"), task="close_box", progress=False)
    with pytest.raises(DatasetImportError, match=r"unknown task 'close_the_box'"):
        import_zarr(_sim_zarr(tmp_path / "b.zarr"), tmp_path / "b", task="close_the_box", progress=False)
    with pytest.raises(DatasetImportError, match=r"unknown level 'L7'"):
        import_zarr(_sim_zarr(tmp_path / "c.zarr"), tmp_path / "c", task="close_box", level="L7", progress=False)
    assert not any((tmp_path / d).exists() for d in ("a", "b", "c"))  # refused before any file
    # at training: metadata that claims a task the data does not fit (edited by hand)
    import_zarr(_sim_zarr(tmp_path / "d.zarr", state_dim=5), tmp_path / "d", progress=False)
    meta_path = tmp_path / "d" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["info"].update(task="close_box", level="L0")
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(SystemExit, match=r"info.task: the proprio of task 'close_box' has 9 dimensions .*, the data's has 5"):
        parse_config(_smoke(tmp_path / "d", tmp_path / "x"))


def test_validation_draws_nothing_from_training_and_resumes_exactly(
    lerobot_dataset, tmp_path, monkeypatch
):
    """Validating every 2 steps or every 5 trains the same weights and gives the same
    figures at the common steps; a run killed at step 5 and resumed keeps its history."""
    _, dst = lerobot_dataset
    runs = {}
    for name, extra in (("every2", ["--val-every", "2"]), ("every5", ["--val-every", "5"])):
        main(_smoke(dst, tmp_path / name, "--model", "pc_dp3", "--val-episodes", "1", "--skip-eval", *extra))
        runs[name] = tmp_path / name
    weights = [load_policy(r / "checkpoint.pt", ema=False).state_dict() for r in runs.values()]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    hist = {n: json.loads((r / "validation.json").read_text())["history"] for n, r in runs.items()}
    assert [h["step"] for h in hist["every2"]] == [2, 4, 6, 8, 10]
    assert hist["every2"][-1] == hist["every5"][-1]  # step 10, identical figures
    # killed after step 5 (the test hook), then resumed
    killed = tmp_path / "killed"
    monkeypatch.setenv("DIPOLE_TRL_STOP_AT_STEP", "5")
    args = _smoke(dst, killed, "--model", "pc_dp3", "--val-episodes", "1", "--skip-eval", "--val-every", "2")
    assert main(args) is None
    assert [h["step"] for h in json.loads((killed / "validation.json").read_text())["history"]] == [2, 4]
    monkeypatch.delenv("DIPOLE_TRL_STOP_AT_STEP")
    main([*args, "--resume"])
    assert json.loads((killed / "validation.json").read_text())["history"] == hist["every2"]


def test_held_out_loss_falls_as_the_policy_learns(lerobot_dataset, tmp_path):
    """The figures measure learning: after 150 steps on the training episodes, the
    held-out loss and action error are below those of the initial weights."""
    _, dst = lerobot_dataset
    cfg = preset_config(
        "smoke", "pc_dp3", dataset=str(dst), out=str(tmp_path / "learn"), num_epochs=1,
        steps_per_epoch=150, checkpoint_every=150, val_every=1, val_episodes=1, lr=3e-3,
        warmup_steps=10, batch_size=16, skip_eval=True,
    )  # fmt: skip
    train(resolve_dataset(cfg))
    history = json.loads((tmp_path / "learn" / "validation.json").read_text())["history"]
    first, last = history[0], history[-1]
    assert last["step"] == 150
    assert last["loss"] < 0.7 * first["loss"], (first, last)
    assert last["action_mse"] < first["action_mse"], (first, last)


# ---------------------------------------------------------------------- refusals
def test_flags_that_contradict_the_data_are_refused_by_name(lerobot_dataset):
    _, dst = lerobot_dataset
    with pytest.raises(SystemExit, match=r"--image-size: got 64, but the dataset .* holds 32"):
        parse_config(_smoke(dst, "runs/x", "--image-size", "64"))
    with pytest.raises(SystemExit, match=r"--num-points: got 128, .* holds 64"):
        parse_config(_smoke(dst, "runs/x", "--num-points=128"))
    with pytest.raises(SystemExit, match=r"--task / --level: .* names no simulator"):
        parse_config(_smoke(dst, "runs/x", "--task", "close_box"))
    # left out, they come from the data; --num-demos defaults to every training episode
    cfg = parse_config(["--dataset", str(dst), "--out", "runs/x", "--val-episodes", "1"])
    assert (cfg.policy.image_size, cfg.policy.num_points, cfg.num_demos) == (S, N, 3)
    # a config built in Python must agree (or go through resolve_dataset)
    with pytest.raises(ConfigError, match=r"--image-size: got 64, .*resolve_dataset"):
        check_dataset(preset_config("quick", dataset=str(dst)))


def test_too_few_episodes_are_refused_before_any_file(lerobot_dataset, tmp_path):
    _, dst = lerobot_dataset
    out = tmp_path / "never"
    with pytest.raises(SystemExit, match=r"--num-demos 10: .* holds 4 episode\(s\), 1 held out .* leaving 3"):
        main(_smoke(dst, out, "--num-demos", "10", "--val-episodes", "1"))
    with pytest.raises(SystemExit, match=r"--val-episodes 4: .* 4 usable episode\(s\); at least one"):
        main(_smoke(dst, out, "--val-episodes", "4"))
    assert not out.exists()


def test_missing_modalities_are_refused_by_name(tmp_path):
    src = _robomimic(tmp_path / "rgb.hdf5", depth=False)
    dst = tmp_path / "rgb_only"
    import_robomimic(src, dst, cameras=["agentview"], proprio=("robot0_eef_pos",), progress=False)
    for model in ("dipole", "pc_dp3"):
        with pytest.raises(SystemExit, match=r"observation.point_cloud.*RGB-only import"):
            parse_config(_smoke(dst, tmp_path / "x", "--model", model))
    # an RGB model trains on it
    assert parse_config(_smoke(dst, tmp_path / "x", "--model", "rgb_resnet18")).num_demos == 4
    # a point-cloud dataset without images refuses the image models
    pc_only = tmp_path / "pc_only"
    with DemonstrationWriter(pc_only) as w:
        for L in (10, 12):
            w.add_episode(
                _episode(L, points=True, rgb=False)
            )
    with pytest.raises(SystemExit, match=r"'observation.rgb'.*an image model needs the RGB"):
        parse_config(_smoke(pc_only, tmp_path / "x", "--model", "rgb_resnet18"))


def _episode(length, *, points=True, rgb=True):
    from tensordict import TensorDict

    entries = {ACTION_KEY: torch.randn(length, 2), PROPRIO_KEY: torch.randn(length, 3)}
    if points:
        entries[POINT_CLOUD_KEY] = torch.randn(length, N, 3)
    if rgb:
        entries[RGB_KEY] = torch.zeros(length, 3, S, S, dtype=torch.uint8)
    return TensorDict(entries, [length])


def test_short_episodes_are_dropped_and_named_nan_statistics_refused(tmp_path):
    root = tmp_path / "short"
    with DemonstrationWriter(root) as w:
        for L in (12, 3, 10, 11):  # the smoke window (2, 8, 4) needs 4 steps
            w.add_episode(_episode(L))
    assert min_episode_length((2, 8, 4)) == 4
    plan = plan_episodes(DatasetLayout.read(root), window=(2, 8, 4), val_episodes=1, seed=0)
    assert plan.dropped == {1: 3} and 1 not in plan.train + plan.val
    cfg = parse_config(_smoke(root, tmp_path / "x", "--val-episodes", "1"))
    assert cfg.num_demos == 2
    with pytest.raises(SystemExit, match=r"--num-demos 3: .* episode\(s\) \[1\] are shorter than the 4 steps"):
        parse_config(_smoke(root, tmp_path / "x", "--val-episodes", "1", "--num-demos", "3"))
    # NaN in the statistics (a damaged metadata.json): refused, naming the key
    meta_path = root / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["normalizer"]["action"]["max"][0] = float("nan")
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(SystemExit, match=r"normalizer\['action'\] is not finite"):
        parse_config(_smoke(root, tmp_path / "x"))
