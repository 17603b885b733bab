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
