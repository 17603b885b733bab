"""The scene as one value: configs/scene.py without torch, its checks and JSON form, and the
same scene reaching the envs, the demonstration store and the evaluation from the flags."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dipole_trl.configs.scene import SUITES, Scene, suite_of

SRC = Path(__file__).resolve().parents[1] / "src"


def _make_scene(**changes) -> Scene:
    base = dict(task="pick_soup", level="L1", variant="shuffled", image_size=32, num_points=64)
    return Scene(**{**base, **changes})


# ---------------------------------------------------------------------- the value itself
def test_importing_the_scene_imports_no_torch():
    code = (
        "import sys\n"
        "import dipole_trl.configs.scene as s\n"
        "s.Scene('close_box').to_dict()\n"
        "assert 'torch' not in sys.modules, sorted(m for m in sys.modules if 'torch' in m)\n"
        "assert 'numpy' not in sys.modules\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(SRC), "PATH": "/usr/bin:/bin"},
    )
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize(
    "scene",
    [
        Scene("close_box"),
        _make_scene(split="ood", seed=7),
        Scene("metaworld/box-close", options={"camera": "corner2", "frames": 3, "flag": True}),
    ],
)
def test_a_scene_round_trips_through_json(scene):
    data = json.loads(json.dumps(scene.to_dict()))
    assert data["suite"] == scene.suite
    again = Scene.from_dict(data)
    assert again == scene and hash(again) == hash(scene)
    assert Scene.from_dict({k: v for k, v in data.items() if k != "suite"}) == scene


def test_options_are_stored_sorted_and_hashable():
    a = Scene("close_box", options={"b": 1, "a": "x"})
    b = Scene("close_box", options=[("a", "x"), ("b", 1)])
    assert a.options == (("a", "x"), ("b", 1)) and a == b and len({a, b}) == 1
    assert a.to_dict()["options"] == {"a": "x", "b": 1}


@pytest.mark.parametrize(
    "kwargs, named",
    [
        (dict(level="L3"), "Scene.level"),
        (dict(split="test"), "Scene.split"),
        (dict(image_size=0), "Scene.image_size"),
        (dict(num_points=-1), "Scene.num_points"),
        (dict(seed=-2), "Scene.seed"),
        (dict(seed=1.5), "Scene.seed"),
        (dict(variant=""), "Scene.variant"),
        (dict(task=""), "Scene.task"),
        (dict(options={"camera": [1, 2]}), "Scene.options['camera']"),
        (dict(options=[("a", 1), ("a", 2)]), "'a' given twice"),
    ],
)
def test_a_bad_field_is_refused_naming_it(kwargs, named):
    with pytest.raises(ValueError, match=named.replace("[", r"\[").replace("]", r"\]")):
        _make_scene(**kwargs)


def test_from_dict_and_replace_name_an_unknown_or_contradicting_field():
    data = _make_scene().to_dict()
    with pytest.raises(ValueError, match="unknown field 'levle'"):
        Scene.from_dict({**data, "levle": "L2"})
    with pytest.raises(ValueError, match="Scene.suite: got 'libero'"):
        Scene.from_dict({**data, "suite": "libero"})
    with pytest.raises(ValueError, match="Scene.task: missing"):
        Scene.from_dict({"level": "L0"})
    with pytest.raises(ValueError, match="unknown field 'colour'"):
        _make_scene().replace(colour="red")
    with pytest.raises(ValueError, match="Scene.level"):
        _make_scene().replace(level="L9")


def test_the_suites_prefixes_are_the_envs():
    from dipole_trl.envs.make import LIBERO_PREFIX, METAWORLD_PREFIX, TASKS

    assert SUITES["metaworld"] == METAWORLD_PREFIX and SUITES["libero"] == LIBERO_PREFIX
    assert {suite_of(t) for t in TASKS} == {"tabletop"}
    assert suite_of("libero/alphabet_soup") == "libero"


# ---------------------------------------------------------------------- the envs
def test_make_env_of_a_scene_is_make_env_of_its_fields():
    from dipole_trl.envs import make_env

    scene = Scene("close_box", "L1", "ood", image_size=24, num_points=32, seed=3)
    a = make_env(scene).reset()
    b = make_env("close_box", "L1", "ood", image_size=24, num_points=32, seed=3).reset()
    for key in (("observation", "rgb"), ("observation", "proprio")):
        assert (a[key] == b[key]).all()
    assert a["observation", "point_cloud"].shape == (32, 3)
    with pytest.raises(TypeError, match=r"the scene holds \['level'\]"):
        make_env(scene, "L0")
    with pytest.raises(TypeError, match=r"the scene holds \['seed'\]"):
        make_env(scene, seed=4)
    with pytest.raises(TypeError, match="scene option 'camera' is not one of task 'close_box'"):
        make_env(scene.replace(options={"camera": "top"}))


def test_a_suite_declares_its_options_once(monkeypatch):
    """A suite whose simulator declares SCENE_OPTIONS receives a scene's options as
    keyword arguments of its constructor (the one place a fourth suite adds them)."""
    from dipole_trl.envs import make_sim
    from dipole_trl.envs.tasks.close_box import CloseBoxEnv

    received = {}

    class WithOptions(CloseBoxEnv):
        SCENE_OPTIONS = {"lid_colour": "red"}

        def __init__(self, *args, lid_colour="red", **kwargs):
            received["lid_colour"] = lid_colour
            super().__init__(*args, **kwargs)

    monkeypatch.setattr("dipole_trl.envs.make.task_class", lambda task: WithOptions)
    make_sim("close_box", suite_options=dict(Scene("close_box", options={"lid_colour": "blue"}).options))
    assert received == {"lid_colour": "blue"}


# ---------------------------------------------------------------------- from the flags
FLAGS = [
    "--preset", "smoke", "--task", "pick_soup", "--level", "L1", "--variant", "shuffled",
    "--seed", "7", "--image-size", "32", "--num-points", "64",
]  # fmt: skip


def test_the_command_line_gives_one_scene():
    from dipole_trl.train import parse_config

    scene = parse_config(FLAGS).scene
    assert scene == Scene("pick_soup", "L1", "iid", "shuffled", 32, 64, 7)


def test_the_demonstration_store_receives_the_command_lines_scene(tmp_path, monkeypatch):
    from dipole_trl.data.demos import dataset_dir
    from dipole_trl.train import demonstrations, parse_config

    cfg = parse_config([*FLAGS, "--data-dir", str(tmp_path)])
    calls = []

    def fake_generate(scene, *, episodes, out, **kwargs):
        calls.append((scene, episodes, Path(out)))
        return {"episodes": episodes}

    monkeypatch.setattr("dipole_trl.data.generate.generate", fake_generate)
    path = demonstrations(cfg, progress=False)
    ((scene, episodes, out),) = calls
    assert scene == cfg.scene and episodes == cfg.num_demos and out == path
    # the directory's name is the one the loose arguments always gave (data on disk found)
    assert path == dataset_dir(
        tmp_path, "pick_soup", "L1", image_size=32, num_points=64, seed=7, variant="shuffled"
    )
    assert path.name.startswith("pick_soup-L1-shuffled-32px-64pts-seed7-v")


def test_generate_records_the_scene_in_the_metadata(tmp_path):
    from dipole_trl.data.generate import generate
    from dipole_trl.data.metadata import read_metadata

    scene = Scene("close_box", "L1", image_size=16, num_points=16, seed=5)
    generate(scene, episodes=1, out=str(tmp_path / "d"), progress=False)
    info = read_metadata(tmp_path / "d")["info"]
    recorded = {k: info[k] for k in ("task", "level", "split", "variant", "seed", "image_size", "num_points")}
    assert recorded == {k: v for k, v in scene.to_dict().items() if k not in ("suite", "options")}
    assert "scene_options" not in info  # no suite options: the metadata keeps its shape
    with pytest.raises(TypeError, match=r"the scene holds \['seed'\]"):
        generate(scene, episodes=1, out=str(tmp_path / "e"), seed=1)


def test_the_evaluation_receives_the_command_lines_scene(monkeypatch):
    import dipole_trl.evaluation.batched_env as batched_env
    from dipole_trl.evaluation import eval_stream, make_cases, run_suite
    from dipole_trl.train import parse_config

    scene = parse_config(FLAGS).scene
    cases = make_cases(scene, splits=["ood"], trials=1)
    assert [(c.task, c.level, c.split, c.variant) for c in cases] == [
        ("pick_soup", "L1", "ood", "shuffled")
    ]
    built = []
    real = batched_env.make_base_env

    def recording(scene, **kwargs):
        env = real(scene, **kwargs)
        built.append((scene, env.sim.level, env.sim.split, env.sim.variant))
        return env

    monkeypatch.setattr(batched_env, "make_base_env", recording)
    rows = run_suite(
        None, cases, seed=scene.seed, baselines=["expert"], num_envs=1, progress=False, max_steps=2
    )
    assert [r["policy"] for r in rows] == ["expert"]
    ((env_scene, level, split, variant),) = set(built)  # SerialEnv may build it twice
    assert (level, split, variant) == ("L1", "ood", "shuffled")
    assert env_scene.task == scene.task and env_scene.seed == eval_stream(scene.seed)
    with pytest.raises(TypeError, match="the scene holds the level"):
        make_cases(scene, "L0")
