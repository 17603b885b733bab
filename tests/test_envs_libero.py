"""Tests of the LIBERO suite on real LIBERO scenes (needs the ``libero`` extra).

Each env builds LIBERO's BDDL scene on robosuite (~5 s) and a control step costs ~0.13 s
on this kind of machine, so the default tests build few envs and step little; the
expert's episodes, the parallel specs and the training cell carry the ``slow`` marker.
"""

from __future__ import annotations

import functools
import sys

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

pytest.importorskip("libero")

from dipole_trl.envs import SimGymEnv, make_base_env, make_env  # noqa: E402
from dipole_trl.envs.core import EVAL_STREAM_OFFSET  # noqa: E402
from dipole_trl.envs.libero import (  # noqa: E402
    PAPER_TASKS,
    LiberoSim,
    libero_task_class,
    libero_task_names,
    require_libero,
)
from dipole_trl.envs.libero.levels import CAMERA_POOLS, LAYOUT_OFFSET, OOD_RING  # noqa: E402
from dipole_trl.envs.make import benchmark_version_of, task_class  # noqa: E402
from dipole_trl.envs.randomization import APPEARANCE_POOLS  # noqa: E402
from dipole_trl.keys import (  # noqa: E402
    DEPTH_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    POINT_CLOUD_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)

TASK = "libero/alphabet_soup"
SMALL = dict(image_size=48, num_points=128)


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def official():
    """The L0 IID env of the evaluation stream: episode k is official init state k."""
    env = make_base_env(TASK, "L0", "iid", seed=EVAL_STREAM_OFFSET + 42, **SMALL)
    yield env
    env.close()


# ---------------------------------------------------------------------- names and errors
def test_every_spelling_of_a_task_is_one_class_and_unknown_ones_list_the_valid():
    names = libero_task_names("libero_object")
    assert len(names) == 10
    by_index = task_class("libero/libero_object/0")
    assert by_index is libero_task_class(names[0]) is task_class(TASK)
    assert by_index.TASK == TASK and by_index.MAX_STEPS == 280 and by_index.SUITE == "libero_object"
    assert {libero_task_class(t).TASK_INDEX for t in PAPER_TASKS} == {0, 5, 6, 9}
    assert task_class("libero/libero_spatial/3").MAX_STEPS == 220
    assert benchmark_version_of(TASK) == LiberoSim.BENCHMARK_VERSION
    with pytest.raises(ValueError, match="valid suites are .*libero_object"):
        task_class("libero/libero_objects/0")
    with pytest.raises(ValueError, match=r"indices 0-9 or .*pick_up_the_butter"):
        task_class("libero/libero_object/pick_up_the_cheese")
    with pytest.raises(ValueError, match="libero/orange_juice"):
        task_class("libero/orange")


def test_missing_extra_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "libero.libero", None)  # what an uninstalled package does
    with pytest.raises(ImportError, match=r"pip install -e '\.\[libero\]'"):
        require_libero()


# ---------------------------------------------------------------------- specs and layout
def test_check_env_specs_and_the_observation_layout():
    env = make_env(TASK, "L2", "ood", seed=0, expert=True, **SMALL)
    check_env_specs(env)
    td = env.reset()
    assert td[RGB_KEY].shape == (3, 48, 48) and td[RGB_KEY].dtype == torch.uint8
    assert td[PROPRIO_KEY].shape == (9,) and td[POINT_CLOUD_KEY].shape == (128, 3)
    assert env.action_spec.shape == (7,) and td["expert_action"].shape == (7,)
    low, high = (torch.tensor(b, dtype=torch.float32) for b in LiberoSim.WORKSPACE)
    pc = td[POINT_CLOUD_KEY]
    assert torch.all(pc >= low - 1e-5) and torch.all(pc <= high + 1e-5)
    # proprio: the grip site's position and unit quaternion, the two finger joints
    sim = env.base_env.sim
    proprio = td[PROPRIO_KEY].numpy()
    assert np.allclose(proprio[:3], sim.data.site_xpos[sim._grip_site], atol=1e-5)
    assert np.linalg.norm(proprio[3:7]) == pytest.approx(1.0, abs=1e-5)
    env.close()


def test_the_gymnasium_adapter_steps_a_libero_task():
    env = SimGymEnv(TASK, "L0", "iid", image_size=32, num_points=32)
    obs, info = env.reset(seed=4)
    assert env.observation_space.contains(obs) and obs["proprio"].shape == (9,)
    obs, reward, terminated, truncated, info = env.step(np.zeros(7, np.float32))
    assert info["success"] is False and not terminated
    env.close()


# ---------------------------------------------------------------------- episodes
def test_evaluation_episodes_are_the_official_init_states(official):
    sim = official.sim
    for k in (0, 1):
        official.reset_state()
        assert official.episode_index == k and sim.official_state == k
        # after the settle steps the objects rest where the official state put them
        state = sim.init_states[k, 1 : 1 + sim.model.nq]
        a = sim._qpos[sim.target]
        assert np.linalg.norm(sim.data.qpos[a : a + 2] - state[a : a + 2]) < 0.01
        assert not sim.env.check_success()


def test_demonstration_episodes_are_seeded_and_never_official():
    env = make_base_env(TASK, "L0", "iid", seed=42, render=False)
    sim = env.sim
    layouts = []
    for _ in range(2):
        env.reset_state()
        assert sim.official_state is None and not sim._is_official()
        layouts.append(np.stack([sim._xy(n).copy() for n in sim.objects]))
    env.stream.restart(42)
    env.reset_state()
    assert np.allclose(np.stack([sim._xy(n) for n in sim.objects]), layouts[0], atol=2e-3)
    assert not np.allclose(layouts[0], layouts[1], atol=2e-3)
    # L0 OOD: the target object lies outside its init region, on OOD_RING of its centre
    ood = make_base_env(TASK, "L0", "ood", seed=42, render=False)
    ood.reset_state()
    s = ood.sim
    r = np.linalg.norm(s._xy(s.target) - s.target_region)
    assert OOD_RING[0] - 0.01 < r < OOD_RING[1] + 0.01 and r > 0.036  # the square's corner
    env.close()
    ood.close()


def test_levels_draw_materials_layout_and_camera_from_their_split():
    for split in ("iid", "ood"):
        env = make_base_env(TASK, "L2", split, seed=3, render=False)
        sim = env.sim
        env.reset_state()
        _, _, fovy = sim.camera_pose
        assert fovy in CAMERA_POOLS["fovy"].values_for(split)
        mat = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_MATERIAL, "floorplane")
        tint = tuple(np.round(sim.model.mat_rgba[mat, :3].astype(float), 4))
        assert any(np.allclose(tint, t, atol=1e-4) for t in APPEARANCE_POOLS["floor_tint"].values_for(split))
        env.close()
    # L0 keeps LIBERO's materials and camera
    env = make_base_env(TASK, "L0", "iid", seed=3, render=False)
    before = env.sim.model.mat_rgba.copy()
    env.reset_state()
    assert np.array_equal(before, env.sim.model.mat_rgba)
    assert np.allclose(env.sim.model.cam_fovy[env.sim._cam], 45.0)
    env.close()
    assert LAYOUT_OFFSET.split_of(LAYOUT_OFFSET.sample(np.random.default_rng(0), "ood")) == "ood"


# ---------------------------------------------------------------------- camera and cloud
def test_points_lie_on_the_surfaces_a_ray_cast_meets_and_the_floor_at_z_zero():
    """Back-projected depth against MuJoCo ray casts from the camera: the target object's
    and the gripper's cloud points lie where the ray through them first meets that body,
    and the floor's pixels back-project to z = 0."""
    env = make_env(TASK, "L0", "iid", seed=EVAL_STREAM_OFFSET + 42, image_size=128, num_points=1024)
    td = env.reset()
    sim = env.base_env.sim
    m = sim.model
    eye = td[EXTRINSICS_KEY][:3, 3].numpy().astype(np.float64)
    points = td[POINT_CLOUD_KEY].numpy().astype(np.float64)
    groups = np.array([0, 1, 1, 0, 0, 0], np.uint8)  # what the camera draws (VISUAL_GROUPS)
    geom = np.zeros(1, np.int32)
    dist, body = np.empty(len(points)), np.empty(len(points), int)
    for i, p in enumerate(points):
        ray = (p - eye) / np.linalg.norm(p - eye)
        dist[i] = mujoco.mj_ray(m, sim.data, eye, ray, groups, 1, -1, geom)
        body[i] = m.geom_bodyid[geom[0]] if geom[0] >= 0 else -1
    err = np.abs(dist - np.linalg.norm(points - eye, axis=1))

    def under(b: int, root: int) -> bool:
        while b > 0 and b != root:
            b = m.body_parentid[b]
        return b == root

    target = np.array([b >= 0 and under(b, m.body(f"{sim.target}_main").id) for b in body])
    gripper = np.array([b >= 0 and under(b, m.body("gripper0_right_gripper").id) for b in body])
    for name, mask in (("target", target), ("gripper", gripper)):
        assert mask.sum() >= 5, name
        assert np.median(err[mask]) < 1e-3 and (err[mask] < 5e-3).mean() > 0.9, name
    # the floor plane at its true height: pixels whose ray meets the floor geom
    depth = td[DEPTH_KEY].numpy().astype(np.float64)
    k = td[INTRINSICS_KEY].numpy().astype(np.float64)
    pose = td[EXTRINSICS_KEY].numpy().astype(np.float64)
    v, u = np.mgrid[0:128:8, 0:128:8]
    d = depth[v, u]
    cam = np.stack([(u - k[0, 2]) * d / k[0, 0], -(v - k[1, 2]) * d / k[1, 1], -d], -1).reshape(-1, 3)
    world = cam @ pose[:3, :3].T + pose[:3, 3]
    floor = m.geom("floor").id
    on_floor = []
    for p in world:
        ray = (p - eye) / np.linalg.norm(p - eye)
        mujoco.mj_ray(m, sim.data, eye, ray, groups, 1, -1, geom)
        on_floor.append(geom[0] == floor)
    on_floor = np.array(on_floor)
    assert on_floor.sum() > 20
    assert np.abs(world[on_floor, 2]).max() < 2e-3
    env.close()


def test_a_goal_the_expert_cannot_play_is_refused_by_name():
    env = make_base_env("libero/libero_goal/0", render=False, expert=True, seed=0)
    assert env.sim.container == ""  # "open the middle drawer": no (In object container)
    with pytest.raises(NotImplementedError, match=r"goals \(In object container\) only"):
        env.sim.expert_action()
    env.close()


# ---------------------------------------------------------------------- evaluation loops
@pytest.mark.parametrize("loop", ["lockstep", "collector"])
def test_both_evaluation_loops_play_the_official_states(loop):
    """The lockstep evaluation and TorchRL's Collector path, on two official init states."""
    from dipole_trl import make_policy
    from dipole_trl.evaluation import evaluate

    torch.manual_seed(0)
    policy = make_policy(
        "dipole", action_dim=7, proprio_dim=9, image_size=32, num_points=64,
        down_dims=(16, 32, 64), num_inference_steps=2, n_obs_steps=2, horizon=8, n_action_steps=4,
    )  # fmt: skip
    result = evaluate(
        policy.eval(), task=TASK, num_trials=2, num_envs=2, seed=EVAL_STREAM_OFFSET + 42,
        max_steps=12, progress=False, loop=loop,
    )  # fmt: skip
    assert (result["trials"], result["successes"], result["mean_episode_length"]) == (2, 0, 12)


# ---------------------------------------------------------------------- expert (slow)
@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(PAPER_TASKS))
def test_the_expert_succeeds_on_two_official_init_states(task):
    env = make_env(task, "L0", "iid", seed=EVAL_STREAM_OFFSET, expert=True, render=False)

    def policy(td):
        td["action"] = td["expert_action"]
        return td

    for k in (0, 1):
        rollout = env.rollout(env.base_env.sim.max_steps, policy)
        assert env.base_env.sim.official_state == k
        assert rollout["next", "success"][-1].item(), (task, k, len(rollout))
    env.close()


@pytest.mark.slow
def test_check_env_specs_parallel():
    from torchrl.envs import ParallelEnv

    env = ParallelEnv(2, functools.partial(make_env, TASK, "L1", **SMALL))
    try:
        env.set_seed(0)
        check_env_specs(env)
    finally:
        env.close()


@pytest.mark.slow
def test_a_smoke_training_cell_generates_trains_and_evaluates_on_libero(tmp_path):
    """generate (LIBERO's sampler, the expert) -> train -> evaluate on the official states."""
    import json

    from dipole_trl.train import main

    out = tmp_path / "run"
    report = main(
        ["--preset", "smoke", "--task", TASK, "--model", "pc_dp3", "--eval-splits", "iid",
         "--data-dir", str(tmp_path / "demos"), "--out", str(out)]
    )  # fmt: skip
    rows = {(r["policy"], r["split"]): r for r in report["rows"]}
    assert {("trained", "iid"), ("blind", "iid"), ("untrained", "iid")} <= set(rows)
    for r in report["rows"]:
        assert r["task"] == TASK and r["trials"] == 2 and 0 < r["mean_episode_length"] <= 280
    assert report["benchmark_version"] == LiberoSim.BENCHMARK_VERSION
    demos = [json.loads(p.read_text()) for p in (tmp_path / "demos").rglob("metadata.json")]
    assert demos and all(d["info"]["task"] == TASK for d in demos)
    assert (out / "results.json").exists()


@pytest.mark.parametrize("module", ["levels", "tasks"])
def test_docstring_examples_run(module):
    import doctest
    import importlib

    mod = importlib.import_module(f"dipole_trl.envs.libero.{module}")
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0 and result.attempted > 0


def test_an_evaluation_batch_beyond_the_memory_is_refused_before_any_work(tmp_path, monkeypatch):
    """A LIBERO env holds ~0.75 GB: a batch that cannot fit is refused at the flags, naming
    --eval-envs and how many fit, before demonstrations or training (nothing is written)."""
    from dipole_trl.train import job

    monkeypatch.setattr(job, "available_memory_gb", lambda: 6.0)
    out = tmp_path / "run"
    argv = ["--preset", "smoke", "--task", "libero/alphabet_soup", "--out", str(out)]
    says = r"--eval-envs: 20 envs .* 15\.0 GB .* 6\.0 GB .* --eval-envs 8 or fewer"
    with pytest.raises(SystemExit, match=says):
        job.parse_config([*argv, "--eval-envs", "20"])
    assert not out.exists()
    assert job.parse_config([*argv, "--eval-envs", "8"]).eval_envs == 8
    assert job.parse_config([*argv, "--eval-envs", "20", "--skip-eval"]).skip_eval
