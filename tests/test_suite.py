"""The evaluation suite: cases -> rows, baselines once per scene, the one seed rule."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dipole_trl import make_policy
from dipole_trl.envs import make_base_env
from dipole_trl.envs.core import episode_seed_of
from dipole_trl.evaluation import (
    EVAL_SEED,
    EvalCase,
    eval_stream,
    evaluate,
    make_cases,
    read_results,
    run_suite,
    write_results,
)
from dipole_trl.evaluation.benchmark_table import expert_demonstrations, table_rows


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _tiny(name="dipole"):
    return make_policy(
        name,
        action_dim=9,
        proprio_dim=9,
        image_size=32,
        num_points=64,
        down_dims=(16, 32, 64),
        num_inference_steps=2,
        n_obs_steps=2,
        horizon=8,
        n_action_steps=4,
    )


# ---------------------------------------------------------------------- the seed rule
@pytest.mark.parametrize("seed", [0, 1, 42, 1000, 2**31 - 1])
def test_evaluation_streams_never_name_a_demonstration_stream(seed):
    # a run seeded s trains on stream s (< 2**31) and is evaluated on 2**31 + s
    assert eval_stream(seed) >= 2**31 and eval_stream(seed) != seed


def test_evaluation_episodes_are_not_demonstration_episodes():
    """Over the first 300 episodes of seeds 0..3, no evaluation layout equals a training one."""
    demo = {episode_seed_of(s, i) for s in range(4) for i in range(300)}
    evals = {episode_seed_of(eval_stream(s), i) for s in range(4) for i in range(300)}
    assert len(demo) == len(evals) == 1200 and not demo & evals
    # and the scenes themselves differ: the box of evaluation episode k is not demo k's
    env = make_base_env("close_box", "L0", "iid", render=False)
    pose = lambda seed: (env.reset_state(seed), env.body_pose_table("box")[0])[1]  # noqa: E731
    for k in range(5):
        assert not np.allclose(
            pose(episode_seed_of(42, k)), pose(episode_seed_of(eval_stream(42), k))
        )
    assert EVAL_SEED == eval_stream(42)


def test_a_seed_outside_the_rule_is_refused():
    with pytest.raises(ValueError, match=r"seed: got 2147483648, expected 0 <= seed < 2\*\*31"):
        eval_stream(2**31)


# ---------------------------------------------------------------------- the suite
def test_suite_rows_baselines_once_per_scene_and_on_the_policy_device():
    policy, untrained = _tiny(), _tiny()
    cases = make_cases("close_box", "L0", splits=["iid"], masked=["none", "rgb"], trials=2)
    still = torch.tensor([[0.0, -0.12, 1.1, 1, 0, 0, 0, 0.04, 0.04]]).expand(5, 9)
    rows = run_suite(
        policy,
        cases,
        seed=3,
        baselines=["untrained", "blind", "expert"],
        untrained=untrained,
        demonstrations=still,
        num_envs=2,
        progress=False,
        max_steps=6,
    )
    assert [(r["policy"], r["masked"]) for r in rows] == [
        ("trained", None),
        ("trained", "rgb"),
        ("untrained", None),
        ("blind", None),
        ("expert", None),
    ]
    for r in rows:
        assert (r["task"], r["level"], r["split"], r["trials"]) == ("close_box", "L0", "iid", 2)
        assert r["stream"] == eval_stream(3) and r["success_rate"] == r["successes"] / 2
    assert rows[0]["model"] == "dipole" and rows[3]["model"] is None
    # the same case and seed give the same row as evaluate() on that stream
    again = evaluate(
        policy,
        task="close_box",
        split="iid",
        num_trials=2,
        num_envs=2,
        seed=eval_stream(3),
        progress=False,
        max_steps=6,
    )
    assert again["successes"] == rows[0]["successes"]
    assert again["mean_episode_length"] == rows[0]["mean_episode_length"]


def test_a_row_store_is_taken_row_by_row_and_refuses_a_file_of_another_kind(
    tmp_path, monkeypatch
):
    import json

    import dipole_trl.evaluation.suite as suite
    from dipole_trl.evaluation import RowStore, fingerprint

    policy, untrained = _tiny(), _tiny()
    cases = make_cases("close_box", "L0", splits=["iid"], masked=["none", "rgb"], trials=2)
    still = torch.tensor([[0.0, -0.12, 1.1, 1, 0, 0, 0, 0.04, 0.04]]).expand(5, 9)
    kw = dict(seed=3, baselines=["untrained", "blind"], untrained=untrained,
              demonstrations=still, num_envs=2, progress=False, max_steps=6)  # fmt: skip
    key = fingerprint(policy, untrained)
    path = tmp_path / "eval_rows.json"
    rows = run_suite(policy, cases, store=RowStore(path, fingerprint=key), **kw)
    assert len(json.loads(path.read_text())["rows"]) == len(rows) == 4
    # a store missing the rgb-masked row and the blind row: only those two are played
    stored = json.loads(path.read_text())
    stored["rows"] = {k: v for k, v in stored["rows"].items() if '"rgb"' not in k
                      and '"blind"' not in k}  # fmt: skip
    path.write_text(json.dumps(stored))
    played, evaluate_rows, blind_rows = [], suite.evaluate, suite.blind_replay

    def counted_evaluate(p, **k):
        played.append(k.get("masked_modality", "untrained"))
        return evaluate_rows(p, **k)

    def counted_blind(d, **k):
        played.append("blind")
        return blind_rows(d, **k)

    monkeypatch.setattr(suite, "evaluate", counted_evaluate)
    monkeypatch.setattr(suite, "blind_replay", counted_blind)
    again = run_suite(policy, cases, store=RowStore(path, fingerprint=key), **kw)
    assert played == ["rgb", "blind"]
    drop = ("seconds",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in again] == [
        {k: v for k, v in r.items() if k not in drop} for r in rows
    ]
    # another file at the store's path is refused by name, and left as it was
    other = tmp_path / "results.json"
    other.write_text(json.dumps({"format": "dipole_trl.results", "rows": []}))
    with pytest.raises(ValueError, match="results.json: format is 'dipole_trl.results', expected 'dipole_trl.eval_rows'"):
        RowStore(other, fingerprint=key)
    assert json.loads(other.read_text())["format"] == "dipole_trl.results"


def test_the_expert_baseline_succeeds_and_blind_replay_of_a_still_arm_does_not():
    cases = [EvalCase("close_box", "L0", split, trials=4) for split in ("iid", "ood")]
    still = torch.tensor([[0.0, -0.12, 1.1, 1, 0, 0, 0, 0.04, 0.04]]).expand(5, 9)
    rows = run_suite(
        None, cases, baselines=["expert", "blind"], demonstrations=still, num_envs=2, progress=False
    )
    rate = {(r["split"], r["policy"]): r["success_rate"] for r in rows}
    assert rate[("iid", "expert")] == rate[("ood", "expert")] == 1.0
    assert rate[("iid", "blind")] == rate[("ood", "blind")] == 0.0


def test_the_benchmark_table_rows_are_the_suites_rows():
    rows = table_rows("close_box", "L0", 3, seed=5)
    direct = run_suite(
        None,
        [EvalCase("close_box", "L0", s, trials=3) for s in ("iid", "ood")],
        seed=5,
        baselines=["expert", "blind"],
        progress=False,
        demonstrations=expert_demonstrations("close_box", "L0", 3, seed=5),
    )
    strip = lambda rs: [{k: v for k, v in r.items() if k != "seconds"} for r in rs]  # noqa: E731
    assert strip(rows) == strip(direct)


def test_bad_baselines_are_refused_by_name():
    with pytest.raises(ValueError, match=r"baselines: got \['oracle'\]"):
        run_suite(None, [], baselines=["oracle"])
    with pytest.raises(ValueError, match="'untrained' needs untrained="):
        run_suite(None, [], baselines=["untrained"])
    with pytest.raises(ValueError, match="'blind' needs demonstrations="):
        run_suite(None, [], baselines=["blind"])


def test_results_file_round_trips_and_refuses_other_formats(tmp_path):
    rows = [
        {
            "task": "close_box",
            "level": "L0",
            "split": "iid",
            "variant": None,
            "masked": None,
            "policy": "trained",
            "model": "dipole",
            "trials": 2,
            "successes": 1,
            "success_rate": 0.5,
        }
    ]
    path = write_results(tmp_path / "r" / "results.json", rows, model="dipole", seed=42)
    data = read_results(path)
    assert data["rows"] == rows and data["benchmark_version"] >= 1 and data["seed"] == 42
    (tmp_path / "bad.json").write_text('{"format": "other", "version": 1}')
    with pytest.raises(ValueError, match="format 'other'"):
        read_results(tmp_path / "bad.json")


def test_results_carry_the_benchmark_version_of_their_suite(tmp_path, monkeypatch):
    from dipole_trl.envs.metaworld.sim import MetaWorldSim
    from dipole_trl.envs.tabletop import BENCHMARK_VERSION

    monkeypatch.setattr(MetaWorldSim, "BENCHMARK_VERSION", BENCHMARK_VERSION + 5)
    mw = write_results(tmp_path / "mw.json", [], task="metaworld/box-close")
    table = write_results(tmp_path / "tt.json", [], task="close_box")
    assert read_results(mw)["benchmark_version"] == BENCHMARK_VERSION + 5
    assert read_results(table)["benchmark_version"] == BENCHMARK_VERSION


def test_baseline_trials_cap_only_the_baseline_rows():
    cases = [EvalCase("close_box", "L0", "iid", trials=4)]
    full = run_suite(None, cases, baselines=["expert"], num_envs=2, progress=False)
    capped = run_suite(
        None, cases, baselines=["expert"], num_envs=2, progress=False, baseline_trials=2
    )
    assert full[0]["trials"] == 4 and capped[0]["trials"] == 2
    policy = _tiny()
    rows = run_suite(
        policy,
        cases,
        baselines=["untrained"],
        untrained=_tiny(),
        num_envs=2,
        progress=False,
        max_steps=4,
        baseline_trials=2,
    )
    assert [(r["policy"], r["trials"]) for r in rows] == [("trained", 4), ("untrained", 2)]
    assert rows[0]["diverged"] == 0
    with pytest.raises(ValueError, match="baseline_trials: got 0"):
        run_suite(None, cases, baselines=["expert"], baseline_trials=0)


def test_the_benchmark_table_resumes_from_its_rows_dir(tmp_path, monkeypatch, capsys):
    """--rows-dir: a finished task and level is stored, and a second run reuses it (nothing
    recomputed); another --episodes is recomputed, not mixed in."""
    from dipole_trl.evaluation import benchmark_table

    argv = ["--tasks", "close_box", "--levels", "L0", "--no-variants", "--rows-dir", str(tmp_path)]
    first = benchmark_table.main([*argv, "--episodes", "2"])
    assert [p.name for p in tmp_path.iterdir()] == ["close_box__L0.json"]

    def recompute(*args, **kwargs):
        raise AssertionError("a stored task and level was computed again")

    monkeypatch.setattr(benchmark_table, "table_rows", recompute)
    assert benchmark_table.main([*argv, "--episodes", "2"]) == first
    with pytest.raises(AssertionError, match="computed again"):
        benchmark_table.main([*argv, "--episodes", "3"])
