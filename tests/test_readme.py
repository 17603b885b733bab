"""The README's commands and quickstart are what a newcomer runs: keep them working."""

import re
from pathlib import Path

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()
CI = (Path(__file__).resolve().parents[1] / ".ci" / "run").read_text()


def test_quickstart_runs():
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    out = namespace["out"]
    assert out["action_pred"].shape == (8, 8, 9) and out["action_chunk"].shape == (8, 4, 9)


def test_ci_runs_the_readme_test_command():
    command = re.search(r"## Run the tests\n\n```bash\n(.*?)\n```", README, re.S).group(1).strip()
    assert command in CI.splitlines()


def test_the_readme_names_the_recipes_true_default_preset():
    from dipole_trl.train import parse_config

    cfg = parse_config([])
    assert cfg.preset == "quick" and "at its default preset, `quick`" in README
    # the quick preset's values, not the paper's, reach the run when no flag is given
    assert (cfg.policy.image_size, cfg.policy.n_obs_steps, cfg.batch_size) == (64, 1, 32)
    main = re.search(r"## Install and run the main job\n\n.*?```bash\n(.*?)\n```", README, re.S)
    assert "--preset" not in main.group(1)


def test_the_readme_multistep_actor_wrapper_block_runs_as_printed():
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    code = next(b for b in blocks if "MultiStepActorWrapper(policy, n_steps=policy.n_action_steps)" in b)
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    rollout = namespace["rollout"]
    assert rollout["action"].shape == (2, 8, 9)
    assert (rollout["action"][:, :4] == rollout["action_chunk"][:, 0]).all()


def test_the_readme_own_data_commands_run_as_printed(tmp_path):
    """Import -> train -> deploy on a LeRobot v2.1 RGB-D directory the test writes with
    pyarrow and PyAV, running the three commands of "Train on your own data" verbatim."""
    import json
    import math
    import os
    import shlex
    import subprocess
    import sys

    import pytest

    for module in ("pyarrow", "av", "cv2"):
        pytest.importorskip(module)
    from _lerobot_v21 import write_lerobot_v21

    section = re.search(r"## Train on your own data\n(.*?)\n## ", README, re.S).group(1)
    commands = re.search(r"```bash\n(.*?)\n```", section, re.S).group(1).splitlines()
    assert [c.split()[:2] for c in commands] == [
        ["python", "-m"],
        ["python", "-m"],
        ["python", "examples/own_robot.py"],
    ]
    assert [c.split()[2] for c in commands[:2]] == ["dipole_trl.data.import_lerobot", "dipole_trl.train"]
    write_lerobot_v21(tmp_path / "my_lerobot_dataset", size=96)
    (tmp_path / "examples").symlink_to(Path(__file__).resolve().parents[1] / "examples")
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    outputs = []
    for command in commands:
        argv = shlex.split(command)
        done = subprocess.run(
            [sys.executable, *argv[1:]], cwd=tmp_path, env=env, capture_output=True, text=True
        )
        assert done.returncode == 0, f"{command}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
        outputs.append(done.stdout)
    results = json.loads((tmp_path / "runs" / "mine" / "results.json").read_text())
    assert results["rows"] == [] and results["validation"]["history"]
    assert "no simulation evaluation" in outputs[1]
    report = json.loads(outputs[2].strip().splitlines()[-1])
    assert report["finite"] and report["steps"] > 0 and math.isfinite(report["action_mse"])
