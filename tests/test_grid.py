"""The grid command as a user runs it: subprocesses, the recipe's smoke preset, real cells."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dipole_trl.evaluation import read_results

MODELS = ["pc_dp3", "dipole"]
CELL = "close_box-L0/seed42"


def _grid(out, *args, models=MODELS, extra=(), env=None, data_dir=None, check=True):
    cmd = [
        sys.executable, "-m", "dipole_trl.experiments.grid",
        "--models", *models, "--tasks", "close_box", "--levels", "L0", "--seeds", "42",
        "--preset", "smoke", "--out", str(out),
        *(["--data-dir", str(data_dir)] if data_dir else []),
        *args, *(["--", *extra] if extra else []),
    ]  # fmt: skip
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **(env or {})}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    if check and proc.returncode != 0:
        raise AssertionError(
            f"{cmd} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
        )
    return proc


def _summary(proc):
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _status(out, model):
    return json.loads((Path(out) / model / CELL / "status.json").read_text())


def _rows(path):
    """A cell's rows without their timings and video paths (they differ from run to run)."""
    rows = read_results(path)["rows"]
    return [{k: v for k, v in r.items() if k not in ("seconds", "videos")} for r in rows]


@pytest.fixture(scope="module")
def killed_and_resumed(tmp_path_factory):
    """pc_dp3 runs to the end; dipole is stopped after step 5 (as if killed), then resumed."""
    out = tmp_path_factory.mktemp("grid")
    first = _grid(out, models=["pc_dp3"])
    first_mtime = (out / "pc_dp3" / CELL / "results.json").stat().st_mtime_ns
    killed = _grid(out, env={"DIPOLE_TRL_STOP_AT_STEP": "5"}, check=False)
    killed_status = _status(out, "dipole")
    resumed = _grid(out)
    return dict(
        out=out,
        first=_summary(first),
        first_mtime=first_mtime,
        killed=killed,
        killed_status=killed_status,
        resumed=_summary(resumed),
    )


def test_bad_names_refused_before_anything_runs(tmp_path, capsys):
    from dipole_trl.experiments.grid import main

    for flag, value, valid in [
        ("--models", "dipol", "pc_dp3"),
        ("--tasks", "close_bx", "close_box"),
        ("--levels", "L9", "L2"),
    ]:
        args = {"--models": ["dipole"], "--tasks": ["close_box"], "--levels": ["L0"]}
        args[flag] = [value]
        argv = ["--preset", "smoke", "--out", str(tmp_path / "g")]
        for name, values in args.items():
            argv += [name, *values]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert flag in err and repr(value) in err and valid in err
        assert not (tmp_path / "g").exists()  # nothing ran, nothing written


def test_mismatched_grid_config_refused(tmp_path):
    from dipole_trl.experiments.grid import GridCell, GridConfig, GridError, load_or_create_grid

    cell = GridCell("dipole", "close_box", "L0", 42)
    load_or_create_grid(tmp_path, GridConfig("smoke", ("--eval-trials", "4")), [cell])
    stored = json.loads((tmp_path / "grid.json").read_text())
    assert stored["preset"] == "smoke" and stored["cells"] == [
        {"model": "dipole", "task": "close_box", "level": "L0", "seed": 42}
    ]
    with pytest.raises(GridError, match="preset = 'smoke'.*preset = 'quick'"):
        load_or_create_grid(tmp_path, GridConfig("quick", ("--eval-trials", "4")), [cell])
    with pytest.raises(GridError, match="extra"):
        load_or_create_grid(tmp_path, GridConfig("smoke", ("--eval-trials", "8")), [cell])
    # the same config may add cells
    load_or_create_grid(
        tmp_path,
        GridConfig("smoke", ("--eval-trials", "4")),
        [GridCell("pc_dp3", "close_box", "L0", 42)],
    )
    assert len(json.loads((tmp_path / "grid.json").read_text())["cells"]) == 2


def test_mismatched_grid_config_refused_by_the_command(tmp_path, capsys):
    from dipole_trl.experiments.grid import GridCell, GridConfig, load_or_create_grid, main

    load_or_create_grid(tmp_path, GridConfig("smoke"), [GridCell("dipole", "close_box", "L0", 42)])
    argv = ["--models", "dipole", "--tasks", "close_box", "--levels", "L0", "--preset", "smoke"]
    assert main([*argv, "--out", str(tmp_path), "--", "--eval-trials", "4"]) == 2
    err = capsys.readouterr().err
    assert "extra = []" in err and "--eval-trials" in err
    assert not (tmp_path / "dipole").exists()  # refused before any cell ran


def test_cell_is_done_reads_results(tmp_path):
    from dipole_trl.evaluation import write_results
    from dipole_trl.experiments.grid import GridCell, cell_is_done

    cell = GridCell("dipole", "close_box", "L0", 42)
    path = cell.directory(tmp_path) / "results.json"
    run = dict(model="dipole", task="close_box", level="L0", seed=42, pretrained=None)
    assert not cell_is_done(cell, tmp_path, "smoke")
    row = dict(split="iid", policy="trained", successes=1, trials=2, success_rate=0.5)
    write_results(path, [row], preset="smoke", **run)
    assert cell_is_done(cell, tmp_path, "smoke")
    assert not cell_is_done(cell, tmp_path, "quick")  # another preset's result
    write_results(path, [], preset="smoke", **run)
    assert not cell_is_done(cell, tmp_path, "smoke")  # no rows
    # a row the tables would refuse is not counted here either
    write_results(path, [{**row, "successes": 3}], preset="smoke", **run)
    assert not cell_is_done(cell, tmp_path, "smoke")  # 3 successes of 2 trials
    write_results(path, [row], preset="smoke", **{**run, "seed": 7})
    assert not cell_is_done(cell, tmp_path, "smoke")  # another cell's file
    path.write_text('{"format": "dipole_trl.results", "version": 1, "rows": [')
    assert not cell_is_done(cell, tmp_path, "smoke")  # corrupt


@pytest.mark.slow
def test_grid_killed_cell_resumes_finished_cell_skipped(killed_and_resumed):
    r = killed_and_resumed
    out = r["out"]
    assert r["first"] == {"done": [f"pc_dp3/{CELL}"], "skipped": [], "failed": []}
    # the stopped cell is recorded as not finished, with its output, and the call fails
    assert r["killed"].returncode == 1, r["killed"].stderr[-3000:]
    killed = _summary(r["killed"])
    assert killed == {"done": [], "skipped": [f"pc_dp3/{CELL}"], "failed": [f"dipole/{CELL}"]}
    assert r["killed_status"]["state"] == "incomplete" and r["killed_status"]["attempts"] == 1
    assert '"stopped_at_step": 5' in r["killed_status"]["error_tail"]
    # resumed: the finished cell is not re-run, the stopped one continues from step 5
    assert r["resumed"] == {"done": [f"dipole/{CELL}"], "skipped": [f"pc_dp3/{CELL}"], "failed": []}
    assert (out / "pc_dp3" / CELL / "results.json").stat().st_mtime_ns == r["first_mtime"]
    assert _status(out, "pc_dp3")["attempts"] == 1
    status = _status(out, "dipole")
    assert status["state"] == "done" and status["attempts"] == 2 and status["error_tail"] is None
    log = (out / "dipole" / CELL / "grid.log").read_text()
    assert '"resumed_from"' in log and "step_00000005.pt" in log and '"step": 5' in log
    for model in MODELS:
        data = read_results(out / model / CELL / "results.json")
        assert data["model"] == model and data["preset"] == "smoke"
        splits = {row["split"] for row in data["rows"] if row["policy"] == "trained"}
        assert splits == {"iid", "ood"}
    # the tables command reads the grid
    tables = subprocess.run(
        [sys.executable, "-m", "dipole_trl.experiments.tables", str(out), "--out", str(out / "t.md")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert tables.returncode == 0, tables.stderr
    assert json.loads(tables.stdout.strip().splitlines()[-1])["cells"] == 2


@pytest.mark.slow
def test_grid_corrupt_results_rerun(killed_and_resumed, tmp_path):
    """A corrupt results.json is moved aside and the cell re-run (from its final checkpoint)."""
    out = killed_and_resumed["out"]
    # a copy of the finished pc_dp3 cell, so the other tests keep theirs
    src = out / "pc_dp3" / CELL
    dst = tmp_path / "pc_dp3" / CELL
    shutil.copytree(src, dst)
    (tmp_path / "grid.json").write_text((out / "grid.json").read_text())
    (dst / "results.json").write_text("{not json")
    proc = _grid(tmp_path, models=["pc_dp3"], data_dir=out / "data")
    assert _summary(proc) == {"done": [f"pc_dp3/{CELL}"], "skipped": [], "failed": []}
    assert (dst / "results.json.corrupt").read_text() == "{not json"
    assert _rows(dst / "results.json") == _rows(src / "results.json")
    assert _status(tmp_path, "pc_dp3")["attempts"] == 2


@pytest.mark.slow
def test_grid_through_local_ray_gives_the_same_rows(killed_and_resumed, tmp_path):
    pytest.importorskip("ray")
    out = killed_and_resumed["out"]
    proc = _grid(tmp_path, "--engine", "ray", "--address", "local", data_dir=out / "data")
    assert sorted(_summary(proc)["done"]) == sorted(f"{m}/{CELL}" for m in MODELS)
    for model in MODELS:
        # the uninterrupted Ray cell equals the local one, killed and resumed included
        assert _rows(tmp_path / model / CELL / "results.json") == _rows(
            out / model / CELL / "results.json"
        )
        assert _status(tmp_path, model)["attempts"] == 1


def test_a_bad_preset_or_flag_is_refused_before_it_is_stored(tmp_path, capsys):
    from dipole_trl.experiments.grid import main

    argv = ["--models", "dipole", "--tasks", "close_box", "--levels", "L0", "--out", str(tmp_path)]
    assert main([*argv, "--preset", "fastest"]) == 2
    assert "--preset: got 'fastest', expected one of" in capsys.readouterr().err
    assert main([*argv, "--preset", "smoke", "--", "--num-epochs", "0"]) == 2
    assert "num_epochs: got 0, expected an integer >= 1" in capsys.readouterr().err
    assert main([*argv, "--preset", "smoke", "--", "--no-such-flag"]) == 2
    assert "--no-such-flag" in capsys.readouterr().err
    # nothing stored: the directory is not locked to the bad configuration
    assert not (tmp_path / "grid.json").exists()


_MARK_CELL = """
import os
open(os.environ["CELL_RAN_FILE"], "a").write("ran\\n")
"""


def test_a_cell_at_another_precision_than_the_finished_ones_is_not_run(
    tmp_path, capsys, monkeypatch
):
    # "auto" is bf16 on an AVX-512 BF16 CPU and fp32 on an AVX2 one; the tables refuse the
    # mix, so the grid refuses to train the cell instead of finding out after it
    from dipole_trl.evaluation import write_results
    from dipole_trl.experiments.grid import GridCell, GridConfig, main, precision_here
    from dipole_trl.optim import autocast_dtype

    recipe = tmp_path / "mark_cell.py"
    recipe.write_text(_MARK_CELL)
    ran = tmp_path / "ran.txt"
    monkeypatch.setenv("CELL_RAN_FILE", str(ran))
    out = tmp_path / "grid"
    finished = GridCell("pc_dp3", "close_box", "L0", 42).directory(out) / "results.json"
    row = dict(split="iid", policy="trained", successes=1, trials=2, success_rate=0.5)
    run = dict(model="pc_dp3", task="close_box", level="L0", seed=42, pretrained=None)
    write_results(finished, [row], preset="smoke", train={"precision": "bf16"}, **run)
    argv = ["--models", "pc_dp3", "dipole", "--tasks", "close_box", "--levels", "L0",
            "--preset", "smoke", "--out", str(out), "--recipe", str(recipe)]  # fmt: skip

    assert main([*argv, "--", "--precision", "fp32"]) == 1
    assert not ran.exists()  # never started
    status = _status(out, "dipole")
    assert status["state"] == "failed" and status["attempts"] == 0
    assert "trains at fp32" in status["error_tail"] and str(finished) in status["error_tail"]
    assert "at bf16" in status["error_tail"]
    assert str(finished) in capsys.readouterr().err
    # at the finished cell's precision it runs (the marker recipe writes no results)
    write_results(finished, [row], preset="smoke", train={"precision": "fp32"}, **run)
    assert main([*argv, "--", "--precision", "fp32"]) == 1  # incomplete: no results.json
    assert ran.read_text() == "ran\n"
    assert _status(out, "dipole")["state"] == "incomplete"
    # "auto" resolves as the training job resolves it on this machine
    cell, data = GridCell("dipole", "close_box", "L0", 42), out / "data"
    auto = "fp32" if autocast_dtype("auto", "cpu") is None else "bf16"
    assert precision_here(cell, out, GridConfig("smoke", ("--precision", "auto")), data) == auto
    # a --recipe's own flag, which the job's parser does not know: no precision to guard
    assert precision_here(cell, out, GridConfig("smoke", ("--recipe-only-flag",)), data) is None


_SLOW_CELL = """
import os, signal, sys, time
open(os.environ["CELL_PID_FILE"], "w").write(str(os.getpid()))
def stop(signum, frame):
    print("cell: stopped by SIGTERM, unwinding", flush=True)
    time.sleep(1.0)  # a run saving its state: the grid must wait for it
    open(os.environ["CELL_PID_FILE"] + ".unwound", "w").write("yes")
    sys.exit(143)
signal.signal(signal.SIGTERM, stop)
print("cell: step 1", flush=True)
time.sleep(120)
"""


def test_a_stopped_grid_stops_and_waits_for_its_cell_and_logs_its_output(tmp_path):
    import signal
    import time

    recipe = tmp_path / "slow_cell.py"
    recipe.write_text(_SLOW_CELL)
    pid_file = tmp_path / "cell.pid"
    out = tmp_path / "grid"
    cmd = [sys.executable, "-m", "dipole_trl.experiments.grid", "--models", "dipole",
           "--tasks", "close_box", "--levels", "L0", "--preset", "smoke", "--out", str(out),
           "--recipe", str(recipe)]  # fmt: skip
    grid = subprocess.Popen(cmd, env={**os.environ, "CELL_PID_FILE": str(pid_file)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    log = out / "dipole" / CELL / "grid.log"
    deadline = time.time() + 600  # a loaded 2-core machine starts the grid slowly
    while not (log.exists() and "cell: step 1" in log.read_text()):  # streamed, not at exit
        assert grid.poll() is None and time.time() < deadline, grid.communicate()
        time.sleep(0.2)
    grid.send_signal(signal.SIGTERM)
    assert grid.wait(timeout=90) != 0
    cell_pid = int(pid_file.read_text())
    assert (tmp_path / "cell.pid.unwound").exists()  # the grid waited for it to unwind
    with pytest.raises(ProcessLookupError):
        os.kill(cell_pid, 0)  # and it is gone
    assert "cell: stopped by SIGTERM, unwinding" in log.read_text()
    status = _status(out, "dipole")
    assert status["state"] == "interrupted" and status["returncode"] == 143
