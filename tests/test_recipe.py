"""The training job as a user runs it: subprocesses of ``python -m dipole_trl.train`` and of
recipes/offline_dipole.py, and ``dipole_trl.train.train`` from Python; smoke preset."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "offline_dipole.py"


def _run(*args, cwd=None, check=True, module=None, env=None):
    env = {
        **os.environ,
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "PYTHONUNBUFFERED": "1",
        **(env or {}),
    }
    cmd = [sys.executable, *(["-m", module] if module else []), *map(str, args)]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, env=env, cwd=cwd or ROOT, timeout=900
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"{cmd} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
        )
    return proc


def _smoke(out, data_dir, *extra, check=True, env=None, recipe=False):
    """The job's (or the recipe's) smoke preset into ``out``, demonstrations from ``data_dir``."""
    return _run(
        *([RECIPE] if recipe else []),
        "--preset",
        "smoke",
        "--out",
        out,
        "--data-dir",
        data_dir,
        *extra,
        check=check,
        env=env,
        module=None if recipe else "dipole_trl.train",
    )


def _losses(run: Path) -> dict[int, float]:
    # a resumed run appends to the same CSV; the last value of a step is the one that counts
    with open(run / "logs" / "train" / "scalars" / "loss.csv") as f:
        return {int(step): float(value) for step, value in csv.reader(f)}


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("demos")


@pytest.fixture(scope="module")
def uninterrupted(data_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    _smoke(out, data_dir, "--skip-eval")
    return out


def test_training_writes_checkpoints_and_logs(uninterrupted):
    assert (uninterrupted / "checkpoint.pt").exists()
    assert sorted(p.name for p in (uninterrupted / "checkpoints").glob("*.pt")) == [
        "step_00000005.pt",
        "step_00000010.pt",
    ]
    losses = _losses(uninterrupted)
    assert sorted(losses) == list(range(1, 11))
    assert all(0 < v < 10 for v in losses.values())
    scalars = {p.stem for p in (uninterrupted / "logs" / "train" / "scalars").glob("*.csv")}
    assert {"loss", "lr", "time_data_s", "time_step_s"} <= scalars
    grads = {
        p.stem for p in (uninterrupted / "logs" / "train" / "scalars" / "grad_norm").glob("*.csv")
    }
    assert grads == {"rgb_encoder", "point_encoder", "proprio_encoder", "fusion", "unet"}
    summary = json.loads((uninterrupted / "train_summary.json").read_text())
    assert summary["steps"] == 10


def test_smoke_pipeline_resumes_exactly_and_evaluates(uninterrupted, data_dir, tmp_path):
    # generate (fixture) -> train -> checkpoint -> interruption -> resume -> evaluate
    out = tmp_path / "resumed"
    # the test hook stops the run after step 5 as if it were killed
    stopped = _smoke(out, data_dir, env={"DIPOLE_TRL_STOP_AT_STEP": "5"})
    assert '"stopped_at_step": 5' in stopped.stdout
    assert not (out / "checkpoint.pt").exists() and not (out / "results.json").exists()
    resumed = _smoke(out, data_dir, "--resume", "--eval-raw")
    assert '"step": 5' in resumed.stdout
    assert _losses(out) == _losses(uninterrupted)  # bit for bit, every step

    report = json.loads((out / "results.json").read_text())
    assert report["format"] == "dipole_trl.results" and report["model"] == "dipole"
    assert report["config"]["preset"] == "smoke" and report["train"]["steps"] == 10
    cells = {(r["policy"], r["split"], r["masked"]) for r in report["rows"]}
    for split in ("iid", "ood"):
        assert {("trained", split, m) for m in (None, "rgb", "point_cloud")} | {
            ("blind", split, None),
            ("untrained", split, None),
            ("trained_raw", split, None),
        } <= cells
    for r in report["rows"]:
        assert r["trials"] == 2 and 0 <= r["successes"] <= 2
        assert r["success_rate"] == r["successes"] / r["trials"]
        assert 0 < r["mean_episode_length"] <= 80
    table = (out / "results.md").read_text()
    assert "| close_box | L0 | iid | dipole | none |" in table and "blind replay" in table
    assert (out / "success.png").stat().st_size > 1000
    assert len(list((out / "videos").glob("*.mp4"))) == 2

    # the separate command evaluates the saved checkpoint on another split
    ev = _run(
        ROOT / "recipes" / "evaluate_checkpoint.py",
        out / "checkpoint.pt",
        "--split",
        "ood",
        "--trials",
        "2",
        "--envs",
        "2",
        "--untrained",
        "--blind-data",
        data_dir / "close_box-L0-32px-64pts-seed42-v2",
        "--out",
        tmp_path / "ev",
    )
    results = json.loads((tmp_path / "ev" / "results.json").read_text())["rows"]
    assert [(r["policy"], r["split"]) for r in results] == [
        ("trained", "ood"),
        ("untrained", "ood"),
        ("blind", "ood"),
    ]
    assert "| close_box | L0 | ood | dipole | none |" in ev.stdout
    # the two recipes give identical rows for the same cell and seed
    same = lambda r: {k: v for k, v in r.items() if k not in ("seconds", "videos")}  # noqa: E731
    recipe_rows = {
        r["policy"]: same(r) for r in report["rows"] if r["split"] == "ood" and r["masked"] is None
    }
    for r in results:
        assert same(r) == recipe_rows[r["policy"]], r["policy"]
    # and the benchmark table's rule: blind replay of the demonstration stream's expert
    from dipole_trl.evaluation import EvalCase, run_suite
    from dipole_trl.evaluation.benchmark_table import expert_demonstrations

    table = run_suite(
        None,
        [EvalCase("close_box", "L0", "ood", trials=2)],
        baselines=["blind"],
        demonstrations=expert_demonstrations("close_box", "L0", 3, seed=42),
        num_envs=2,
        progress=False,
    )
    assert same(table[0]) == recipe_rows["blind"]

    # an intermediate checkpoint is a point of the success-against-steps curve
    from dipole_trl.experiments.rates import pool_seeds
    from dipole_trl.experiments.steps import main as steps

    stored = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert stored["train"]["steps"] == 10 and stored["config"]["seed"] == 42
    _run(ROOT / "recipes" / "evaluate_checkpoint.py", out / "checkpoints" / "step_00000005.pt",
         "--split", "ood", "--trials", "2", "--envs", "2", "--out", tmp_path / "ev5")  # fmt: skip
    early = json.loads((tmp_path / "ev5" / "results.json").read_text())
    assert early["train"]["steps"] == 5
    assert steps([str(tmp_path / "ev"), str(tmp_path / "ev5"), "--out", str(tmp_path / "s.md"),
                  "--plot", str(tmp_path / "s.png")]) == 0  # fmt: skip
    curve = (tmp_path / "s.md").read_text()
    for at, rows in ((5, early["rows"]), (10, results)):
        ood = next(r for r in rows if r["policy"] == "trained")
        expected = pool_seeds({42: (ood["successes"], 2)})
        assert f"| `dipole` | close_box | L0 | ood | {at} | {expected} |" in curve
    assert (tmp_path / "s.png").stat().st_size > 1000


def test_corrupt_checkpoint_is_refused(uninterrupted, data_dir, tmp_path):
    out = tmp_path / "corrupt"
    (out / "checkpoints").mkdir(parents=True)
    good = (uninterrupted / "checkpoints" / "step_00000005.pt").read_bytes()
    (out / "checkpoints" / "step_00000005.pt").write_bytes(good[: len(good) // 3])
    proc = _smoke(out, data_dir, "--skip-eval", "--resume", check=False)
    assert proc.returncode != 0
    assert "step_00000005.pt is corrupt or partial" in proc.stderr


def test_mismatched_checkpoint_is_refused(uninterrupted, data_dir, tmp_path):
    out = tmp_path / "mismatch"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "step_00000005.pt").write_bytes(
        (uninterrupted / "checkpoints" / "step_00000005.pt").read_bytes()
    )
    proc = _smoke(out, data_dir, "--skip-eval", "--resume", "--model", "pc_dp3", check=False)
    assert proc.returncode != 0
    assert (
        "does not match this run's policy: model is 'dipole' in the checkpoint and 'pc_dp3' here"
    ) in proc.stderr


def test_ddp_two_cpu_ranks_stay_in_sync(uninterrupted, data_dir, tmp_path):
    out = tmp_path / "ddp"
    _run(
        "--nproc_per_node=2",
        "-m",
        "dipole_trl.train",
        "--preset",
        "smoke",
        "--out",
        out,
        "--data-dir",
        data_dir,
        "--skip-eval",
        module="torch.distributed.run",
    )
    summary = json.loads((out / "train_summary.json").read_text())
    assert summary["ranks"] == 2 and summary["ranks_in_sync"] is True
    assert len(summary["param_checksums"]) == 2
    # and the ranks really saw different data: a single process ends elsewhere
    single = json.loads((uninterrupted / "train_summary.json").read_text())
    assert summary["final_loss"] != single["final_loss"]


def test_bad_flags_are_named():
    proc = _run(RECIPE, "--preset", "fast", check=False)
    assert (
        proc.returncode != 0
        and "--preset: got 'fast', expected one of ['paper', 'quick', 'smoke']" in proc.stderr
    )
    proc = _run(RECIPE, "--dropout-granularity", "batch", check=False)
    assert proc.returncode != 0 and "invalid choice 'batch' for argument" in proc.stderr
    assert "--dropout-granularity" in proc.stderr
    # a contradictory flag is refused by the config, naming the field
    proc = _run(RECIPE, "--model", "dipole_no_dropout", "--dropout-p", "0.5", check=False)
    assert proc.returncode != 0 and "dropout_p: got 0.5" in proc.stderr
    assert "'dipole_no_dropout' model" in " ".join(proc.stderr.split())
    proc = _run(RECIPE, "--dart-noise=-0.01", check=False)
    assert proc.returncode != 0 and "--dart-noise: got -0.01, expected metres >= 0" in proc.stderr
    proc = _run(RECIPE, "--dart-steps", "16", check=False)
    assert proc.returncode != 0 and "--dart-steps: got 16 with --dart-noise 0.0" in proc.stderr


def test_sigterm_is_reported_on_stderr(uninterrupted, data_dir, tmp_path):
    import signal
    import time

    out = tmp_path / "terminated"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "dipole_trl.train", "--preset", "smoke", "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--data-dir", str(data_dir)], stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT
    )
    deadline = time.monotonic() + 300
    while not (out / "checkpoints" / "step_00000005.pt").exists():
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()[-3000:]
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)  # a scheduler's preemption, during training or evaluation
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM
    assert "dipole_trl.train: stopped by signal SIGTERM; --resume continues" in stderr
    assert not (out / "results.json").exists()


def test_a_run_stopped_during_its_evaluation_plays_only_the_rows_it_lacks(
    uninterrupted, data_dir, tmp_path
):
    import shutil
    import signal
    import time

    def trained_copy(name):  # the trained run, its evaluation not begun
        out = tmp_path / name
        shutil.copytree(uninterrupted, out)
        return out

    iid = ("--eval-splits", "iid")  # five rows: three maskings, the untrained net, blind replay
    whole = trained_copy("whole")
    _smoke(whole, data_dir, "--resume", *iid)
    assert not (whole / "eval_rows.json").exists()  # results.json holds the rows now

    out = trained_copy("stopped")
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "dipole_trl.train", "--preset", "smoke", "--out", str(out),
           "--data-dir", str(data_dir), "--resume", *iid]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=ROOT)  # fmt: skip
    store = out / "eval_rows.json"
    deadline = time.monotonic() + 300
    while not (store.exists() and len(json.loads(store.read_text())["rows"]) >= 2):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()[-3000:]
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)  # preempted during the evaluation, two rows in
    proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM and not (out / "results.json").exists()
    kept = json.loads(store.read_text())["rows"]
    resumed = _smoke(out, data_dir, "--resume", *iid)
    # the rows finished before the stop are taken, not played again; the others are played
    assert resumed.stdout.count("taken from eval_rows.json") == len(kept) >= 2
    rows = json.loads((out / "results.json").read_text())["rows"]
    expected = json.loads((whole / "results.json").read_text())["rows"]
    assert len(rows) == len(expected) > len(kept)

    def played(r):  # what the episodes decided, not how long they took or where videos went
        return {k: v for k, v in r.items() if k not in ("seconds", "videos")}

    assert [played(r) for r in rows] == [played(r) for r in expected]
    assert not store.exists()
    # (rows of other weights are set aside, never taken: tests/test_suite.py)


def test_the_offline_signal_reads_every_checkpoint_on_held_out_episodes(
    uninterrupted, data_dir, tmp_path, capsys
):
    import csv as csv_module

    from dipole_trl.checkpoint import load_policy
    from dipole_trl.data.metadata import read_metadata
    from dipole_trl.experiments.offline_signal import main as offline_signal
    from dipole_trl.train.validation import OfflineValidation

    held_out = tmp_path / "held_out"
    store = tmp_path / "signal.json"
    argv = [str(uninterrupted), "--data-dir", str(held_out), "--json", str(store),
            "--out", str(tmp_path / "signal.md"), "--plot", str(tmp_path / "signal.png"),
            "--episodes", "2", "--windows", "8"]  # fmt: skip
    assert offline_signal(argv) == 0
    rows = json.loads(store.read_text())["rows"]
    assert [r["step"] for r in rows] == [5, 10] and rows[0]["model"] == "dipole"
    # the held-out episodes are of the held-out stream, not the run's own demonstrations
    (root,) = [p.parent for p in held_out.rglob("metadata.json")]
    assert "seed1000" in root.name and read_metadata(root)["num_episodes"] == 2
    # each figure is the checkpoint's EMA weights on those windows, each masking its own
    policy = load_policy(uninterrupted / "checkpoints" / "step_00000010.pt")
    direct = OfflineValidation(root, policy.config, [0, 1], windows=8, sample=False)(policy)
    for name in ("loss", "loss_rgb_masked", "loss_point_cloud_masked"):
        assert rows[1][name] == pytest.approx(direct[name], rel=1e-6)
    assert rows[1]["loss_rgb_masked"] != rows[1]["loss"] != rows[0]["loss"]
    # the gradient-norm ratio: the logged norms of steps 6..10, point over RGB

    def logged(part):
        path = uninterrupted / "logs/train/scalars/grad_norm" / f"{part}.csv"
        with path.open() as f:
            values = [float(v) for s, v in csv_module.reader(f) if 5 < int(s) <= 10]
        return sum(values) / len(values)

    ratio = logged("point_encoder") / logged("rgb_encoder")
    assert rows[1]["point_over_rgb"] == pytest.approx(ratio)
    assert (tmp_path / "signal.png").stat().st_size > 1000
    assert "| 10 | " in (tmp_path / "signal.md").read_text()
    # a second call computes nothing: every checkpoint's row is kept
    capsys.readouterr()
    assert offline_signal(argv) == 0
    assert '"loss":' not in capsys.readouterr().out
    assert json.loads(store.read_text())["rows"] == rows
    # held-out episodes that are the run's own are refused, naming the seed
    with pytest.raises(ValueError, match="--held-out-seed 42 is the run's own seed"):
        offline_signal([*argv[:3], "--json", str(tmp_path / "b.json"), "--held-out-seed", "42"])


def test_wandb_logger_writes_an_offline_run(data_dir, tmp_path):
    pytest.importorskip("wandb")  # the optional extra: pip install -e '.[wandb]'
    out = tmp_path / "wandb"
    _smoke(out, data_dir, "--skip-eval", "--logger", "wandb", "--num-epochs", "1")
    runs = list((out / "logs" / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(runs) == 1 and runs[0].stat().st_size > 0


@pytest.mark.slow  # 20-31 s on 2 cores
def test_bf16_training_runs_and_is_recorded(uninterrupted, data_dir, tmp_path):
    out = tmp_path / "bf16"
    _smoke(out, data_dir, "--skip-eval", "--precision", "bf16")
    summary = json.loads((out / "train_summary.json").read_text())
    assert summary["precision"] == "bf16" and summary["steps"] == 10
    losses, reference = _losses(out), _losses(uninterrupted)
    assert all(0 < v < 10 for v in losses.values())
    # the same draws through bf16 networks: close to the fp32 run's losses, not equal
    assert losses != reference
    assert all(abs(losses[s] - reference[s]) < 0.1 * reference[s] for s in range(1, 4))
    proc = _smoke(tmp_path / "bad", data_dir, "--skip-eval", "--precision", "fp16", check=False)
    assert proc.returncode != 0 and "invalid choice 'fp16' for argument" in proc.stderr


def test_dropout_granularity_and_rgb_lr_reach_the_run(data_dir, tmp_path):
    from dipole_trl.checkpoint import build_policy, load_checkpoint

    out = tmp_path / "flags"
    _smoke(
        out,
        data_dir,
        "--skip-eval",
        "--num-epochs",
        "1",
        "--dropout-granularity",
        "sample",
        "--dropout-keep-one",
        "True",  # a model-dependent field: None (the model's value), True or False
        "--rgb-lr",
        "3e-5",
        "--lr",
        "3e-4",
    )
    state = load_checkpoint(out / "checkpoint.pt")
    policy_cfg = state["policy"]
    assert policy_cfg["dropout_granularity"] == "sample" and policy_cfg["dropout_keep_one"]
    groups = state["optimizer"]["param_groups"]
    assert [g["initial_lr"] for g in groups] == [3e-4, 3e-5]
    assert all(g["fused"] for g in groups)  # the fused AdamW kernel on the CPU
    # the second group holds exactly the RGB encoder's parameters
    policy = build_policy(state["policy"])
    rgb = len(list(policy.obs_encoder.rgb_encoder.parameters()))
    assert (
        len(groups[1]["params"]) == rgb
        and len(groups[0]["params"]) == len(list(policy.parameters())) - rgb
    )


def test_eval_splits_limit_the_evaluated_splits(data_dir, tmp_path):
    out = tmp_path / "iid_only"
    _smoke(out, data_dir, "--num-epochs", "1", "--eval-splits", "iid", "--no-eval-masked")
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert {r["split"] for r in rows} == {"iid"}
    assert {r["policy"] for r in rows} == {"trained", "untrained", "blind"}
    bad = _smoke(tmp_path / "bad", data_dir, "--eval-splits", "test", check=False)
    assert bad.returncode != 0 and "eval-splits" in bad.stderr


@pytest.mark.slow  # 20-31 s on 2 cores
def test_dart_noise_reaches_the_demonstrations_and_the_results(data_dir, tmp_path):
    out = tmp_path / "dart"
    _smoke(out, data_dir, "--num-epochs", "1", "--eval-splits", "iid", "--no-eval-masked",
           "--dart-noise", "0.005", "--dart-steps", "8")  # fmt: skip
    (dataset,) = data_dir.glob("*-dart5mm-first8")
    info = json.loads((dataset / "metadata.json").read_text())["info"]
    assert (info["dart_noise"], info["dart_steps"]) == (0.005, 8)
    config = json.loads((out / "results.json").read_text())["config"]
    assert (config["dart_noise"], config["dart_steps"]) == (0.005, 8)


@pytest.mark.slow  # 20-31 s on 2 cores
def test_a_pretrained_multimae_encoder_reaches_the_run_and_is_recorded(data_dir, tmp_path):
    from dipole_trl.checkpoint import load_policy
    from dipole_trl.modules.baselines import pretrained_from

    _smoke(tmp_path / "first", data_dir, "--skip-eval", "--num-epochs", "1")  # the demos exist
    demos = next(data_dir.glob("close_box-L0-32px-64pts-seed42-v*"))
    ckpt = tmp_path / "mae.pt"
    _run(
        "-m",
        "dipole_trl.pretrain.multimae",
        demos,
        "--out",
        ckpt,
        "--steps",
        "2",
        "--batch-size",
        "4",
        "--config",
        "cpu",
        "--decoder-dim",
        "32",
        "--decoder-depth",
        "1",
    )
    out = tmp_path / "mae_run"
    _smoke(
        out,
        data_dir,
        "--skip-eval",
        "--num-epochs",
        "1",
        "--model",
        "rgbd_multimae",
        "--pretrained",
        ckpt,
    )
    assert pretrained_from(load_policy(out / "checkpoint.pt")) == str(ckpt)


def test_the_recipe_trains_what_the_job_trains(uninterrupted, data_dir, tmp_path):
    """recipes/offline_dipole.py, read top to bottom, is python -m dipole_trl.train: the
    same loss at every step and the same weights, then the job's evaluation."""
    from dipole_trl.checkpoint import load_checkpoint

    out = tmp_path / "recipe"
    _smoke(out, data_dir, "--eval-splits", "iid", recipe=True)
    assert _losses(out) == _losses(uninterrupted)  # exactly, every step
    mine, job = load_checkpoint(out / "checkpoint.pt"), load_checkpoint(uninterrupted / "checkpoint.pt")
    assert mine["step"] == job["step"] == 10 and mine["policy"] == job["policy"]
    for part in ("model", "ema", "optimizer"):  # bit for bit
        torch.testing.assert_close(mine[part], job[part], rtol=0, atol=0)
    summary = json.loads((out / "train_summary.json").read_text())
    assert summary == json.loads((uninterrupted / "train_summary.json").read_text())
    report = json.loads((out / "results.json").read_text())
    assert report["format"] == "dipole_trl.results" and report["train"] == summary
    assert {(r["policy"], r["split"], r["masked"]) for r in report["rows"]} == {
        ("trained", "iid", None), ("trained", "iid", "rgb"), ("trained", "iid", "point_cloud"),
        ("untrained", "iid", None), ("blind", "iid", None),
    }  # fmt: skip
    assert "| close_box | L0 | iid | dipole | none |" in (out / "results.md").read_text()


def test_the_recipe_leaves_resume_and_ddp_to_the_job(data_dir, tmp_path):
    out = tmp_path / "refused"
    proc = _smoke(out, data_dir, "--resume", check=False, recipe=True)
    assert proc.returncode != 0 and "python -m dipole_trl.train resumes" in proc.stderr
    proc = _smoke(out, data_dir, check=False, recipe=True, env={"WORLD_SIZE": "2", "RANK": "0"})
    assert proc.returncode != 0 and "WORLD_SIZE is 2 (a torchrun launch)" in proc.stderr
    assert "torchrun --nproc_per_node=N -m dipole_trl.train" in proc.stderr
    assert not out.exists()  # refused before any work


def test_train_from_python_is_the_command_lines_job(uninterrupted, data_dir, tmp_path):
    # python -m dipole_trl.train parses the same flags as the recipe and names the same errors
    proc = _run("--preset", "fast", module="dipole_trl.train", check=False)
    assert proc.returncode != 0 and "--preset: got 'fast', expected one of" in proc.stderr
    # and train(cfg) from Python trains exactly what the command line trained
    from dipole_trl.configs.run import preset_config
    from dipole_trl.train import train

    out = tmp_path / "in_process"
    cfg = preset_config("smoke", out=str(out), data_dir=str(data_dir), skip_eval=True)
    summary = train(cfg)
    assert summary["steps"] == 10 and summary["ranks"] == 1
    # the same job: the same losses, up to the reduction order of another thread count
    got, expected = _losses(out), _losses(uninterrupted)
    assert got.keys() == expected.keys()
    assert all(got[k] == pytest.approx(expected[k], rel=1e-4) for k in got)
    stored = json.loads((out / "config.json").read_text())
    assert stored["preset"] == "smoke" and stored["variant"] is None
    # device auto resolves here to the CPU, and the run records what it ran on
    assert stored["device"] == "auto" and stored["runtime"]["device"] == "cpu"
    assert stored["runtime"]["precision"] == "fp32" and stored["runtime"]["torch"] == torch.__version__


# ------------------------------------------------------------------ nothing silently wrong
def test_a_diverging_run_stops_by_name_before_any_checkpoint(data_dir, tmp_path):
    out = tmp_path / "diverged"
    proc = _smoke(out, data_dir, "--skip-eval", "--lr", "1e30", check=False)
    assert proc.returncode != 0
    assert "training diverged: the loss is not finite (NaN or inf) since step" in proc.stderr
    assert not (out / "checkpoint.pt").exists() and not list(out.glob("checkpoints/*.pt"))


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--num-epochs", "0"], "num_epochs: got 0, expected an integer >= 1"),
        (["--num-epochs", "-1"], "num_epochs: got -1, expected an integer >= 1"),
        (["--steps-per-epoch", "0"], "steps_per_epoch: got 0"),
        (["--num-demos", "0"], "num_demos: got 0"),
        (["--batch-size", "0"], "batch_size: got 0"),
        (["--checkpoint-every", "0"], "checkpoint_every: got 0"),
        (["--log-every", "0"], "log_every: got 0"),
        (["--eval-trials", "0"], "eval_trials: got 0"),
        (["--image-size", "4"], "image_size: got 4, expected >= 32"),
        (["--lr", "0"], "lr: got 0.0, expected a finite learning rate > 0"),
        (["--level", "L7"], "--level: got 'L7'"),
        (["--task", "close_boxx"], "unknown task 'close_boxx'"),
    ],
)
def test_every_run_field_is_checked_before_any_work(flags, message, capsys):
    from dipole_trl.train import parse_config

    with pytest.raises(SystemExit) as err:
        parse_config(["--preset", "smoke", *flags])
    # tyro draws the policy's errors in a box: read its text as one line
    said = f"{err.value.code} {capsys.readouterr().err}".replace("│", " ")
    assert message in " ".join(said.split()), said


def _a_run_directory(out: Path, data_dir: Path) -> Path:
    """What a smoke run leaves in ``out`` (its config.json, checkpoints), without training."""
    from dataclasses import asdict

    from dipole_trl.configs.run import preset_config

    cfg = preset_config("smoke", out=str(out), data_dir=str(data_dir), skip_eval=True)
    (out / "checkpoints").mkdir(parents=True)
    (out / "config.json").write_text(json.dumps({**asdict(cfg), "policy": cfg.policy.to_dict()}))
    for name in ("checkpoints/step_00000005.pt", "checkpoints/step_00000010.pt", "checkpoint.pt"):
        (out / name).write_bytes(b"weights of the first run")
    return out


def test_a_reused_out_is_refused_and_overwrite_clears_only_a_run(data_dir, tmp_path):
    from dipole_trl.configs.policy import ConfigError
    from dipole_trl.configs.run import preset_config
    from dipole_trl.train import prepare_out, train

    out = _a_run_directory(tmp_path / "reused", data_dir)
    cfg = preset_config("smoke", out=str(out), data_dir=str(data_dir), skip_eval=True)
    with pytest.raises(ConfigError, match=r"--out .*reused: holds \['checkpoint.pt', 'checkpoints'"):
        train(cfg)  # refused before any work: no demonstration, no step
    assert (out / "checkpoints" / "step_00000005.pt").read_bytes() == b"weights of the first run"
    (out / "notes.txt").write_text("a user's file")
    overwrite = preset_config("smoke", out=str(out), data_dir=str(data_dir), overwrite=True)
    with pytest.raises(ConfigError, match=r"also holds \['notes.txt'\].*nothing was deleted"):
        prepare_out(out, overwrite)
    assert (out / "checkpoint.pt").exists()
    (out / "notes.txt").unlink()
    (out / ".checkpoint.pt.k1ll3d.tmp").write_bytes(b"partial")  # a killed save's leftover
    prepare_out(out, overwrite)
    assert list(out.iterdir()) == []
    # and the command line says so without a traceback
    proc = _smoke(_a_run_directory(tmp_path / "again", data_dir), data_dir, "--skip-eval", check=False)
    assert proc.returncode != 0 and "error: --out" in proc.stderr and "--overwrite" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_resume_refuses_every_changed_training_field_by_name(data_dir, tmp_path):
    from dipole_trl.checkpoint import restore_training_state, save_checkpoint
    from dipole_trl.configs.policy import ConfigError
    from dipole_trl.configs.run import check_resume, preset_config
    from dipole_trl.train import train

    out = _a_run_directory(tmp_path / "changed", data_dir)
    changed = preset_config(
        "smoke", out=str(out), data_dir=str(data_dir), resume=True, skip_eval=True,
        lr=5e-4, batch_size=8, num_epochs=14,
    )  # fmt: skip
    with pytest.raises(ConfigError) as err:
        train(changed)  # refused before any work
    said = str(err.value)
    assert "config.json holds a run started with other settings" in said
    for part in ("batch_size: 4 in the run, 8 now", "num_epochs: 2 in the run, 14 now",
                 "lr: 0.0001 in the run, 0.0005 now"):  # fmt: skip
        assert part in said, said
    # the checkpoint's own record is checked too (a run directory without config.json)
    stored = json.loads((out / "config.json").read_text())
    ckpt = save_checkpoint(tmp_path / "step.pt", {"policy": changed.policy.to_dict(), "config": stored})
    with pytest.raises(ConfigError, match=r"checkpoint .*step.pt holds a run started .*lr: 0.0001"):
        restore_training_state(
            ckpt, config=changed.policy, policy=None, ema=None, optimizer=None, scheduler=None,
            sampler=None, check_run=lambda s: check_resume(s, changed, f"checkpoint {ckpt}"),
        )  # fmt: skip
    # where files live, speed and evaluation may change; nothing that moves a weight
    check_resume(stored, preset_config("smoke", out="elsewhere", data_dir=str(data_dir),
                                       resume=True, eval_trials=7, prefetch=2), "config.json")  # fmt: skip
    with pytest.raises(ConfigError, match=r"policy.down_dims: \[16, 32, 64\] in the run"):
        bigger = preset_config("smoke", data_dir=str(data_dir), resume=True)
        bigger.policy = bigger.policy.replace(down_dims=(32, 64, 128))
        check_resume(stored, bigger, "config.json")
