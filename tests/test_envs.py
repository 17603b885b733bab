"""Tests of the tabletop benchmark: levels, splits, observations, specs, experts."""

from __future__ import annotations

import functools
import math

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from dipole_trl.envs import LEVELS, SPLITS, TASKS, make_base_env, make_env
from dipole_trl.envs.randomization import (
    APPEARANCE_POOLS,
    CAMERA_POOLS,
    TABLE_YAW_POOL,
    CellPool,
    Pool,
)
from dipole_trl.envs.mjcf import TABLE_HEIGHT
from dipole_trl.keys import (
    DEPTH_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)
from dipole_trl.transforms import back_project

ALL_TASKS = sorted(TASKS)


def _make_base(task="close_box", level="L0", split="iid", **kwargs):
    kwargs.setdefault("image_size", 64)
    return make_base_env(task, level, split, **kwargs)


def _scene_state(env):
    """What each level may change: appearance, table pose, camera."""
    m = env.model
    appearance = np.concatenate(
        [m.geom_rgba.ravel(), m.mat_rgba.ravel(), m.geom_matid.astype(float)]
    )
    table = m.body_quat[env.body_id("table")].copy()
    cam = np.concatenate([m.cam_pos.ravel(), m.cam_quat.ravel(), m.cam_fovy.ravel()])
    return appearance, table, cam


# ---------------------------------------------------------------------- names and errors
@pytest.mark.parametrize(
    "kwargs, listed",
    [
        ({"task": "open_box"}, "close_box"),
        ({"task": "close_box", "level": "L3"}, "L2"),
        ({"task": "close_box", "split": "test"}, "ood"),
        ({"task": "close_box", "variant": "teapot"}, "unseen_region"),
    ],
)
def test_unknown_names_list_the_valid_ones(kwargs, listed):
    with pytest.raises(ValueError, match=listed):
        make_env(**kwargs, image_size=32, num_points=16)


def test_six_tasks_are_registered():
    expected = {"close_box", "stack_cube", "pick_soup", "pick_butter", "pick_juice", "pick_tomato"}
    assert expected == set(TASKS)


def test_receptacle_variant_on_a_task_without_receptacle_is_an_error():
    with pytest.raises(ValueError, match="unseen_region"):
        _make_base("close_box", variant="bowl", render=False)


@pytest.mark.parametrize("task", ["pick_soup", "pick_butter", "pick_juice", "pick_tomato"])
def test_clutter_has_distractors_sharing_shape_or_colour(task):
    env = _make_base(task, render=False)
    objects = env.objects()
    (_, shape, colour), distractors = objects[0], objects[1:]
    assert len(distractors) >= 3
    assert any(s == shape and c != colour for _, s, c in distractors)
    assert any(s != shape and c == colour for _, s, c in distractors)
    assert all((s, c) != (shape, colour) for _, s, c in distractors)


# ---------------------------------------------------------------------- pools
def _all_pools():
    pools = [*APPEARANCE_POOLS.values(), *CAMERA_POOLS.values(), TABLE_YAW_POOL]
    pools += [cls.PLACEMENT for cls in TASKS.values()]
    return pools


@pytest.mark.parametrize("pool", _all_pools(), ids=lambda p: p.name)
def test_iid_and_ood_pools_are_disjoint_and_cover(pool):
    if isinstance(pool, Pool):
        iid, ood = set(pool.values_for("iid")), set(pool.values_for("ood"))
        assert iid and ood and not iid & ood
        assert iid | ood == set(pool.values)
    else:
        iid, ood = set(pool.cells_for("iid")), set(pool.cells_for("ood"))
        assert iid and ood and not iid & ood
        assert len(iid | ood) == math.prod(pool.bins)
        rng = np.random.default_rng(0)
        for split in SPLITS:
            assert all(pool.split_of(pool.sample(rng, split)) == split for _ in range(50))


def test_cell_pool_ood_values_lie_in_the_last_band():
    pool = CellPool("t", low=(0.0, 0.0), high=(1.0, 1.0), bins=(8, 4))
    rng = np.random.default_rng(1)
    ood = np.array([pool.sample(rng, "ood") for _ in range(200)])
    iid = np.array([pool.sample(rng, "iid") for _ in range(200)])
    assert np.all(ood[:, 0] >= 7 / 8) and np.all(iid[:, 0] < 7 / 8)
    # the other axis is drawn over its whole range in both splits
    assert ood[:, 1].min() < 0.1 and ood[:, 1].max() > 0.9


def test_a_cell_pool_without_an_axis_to_split_is_refused():
    with pytest.raises(ValueError, match="no cell to hold out"):
        CellPool("t", low=(0.0, 0.0), high=(1.0, 1.0), bins=(1, 1))


@pytest.mark.parametrize(
    "pool",
    [cls.PLACEMENT for cls in TASKS.values()] + [TASKS["pick_soup"].RECEPTACLE_PLACEMENT],
    ids=lambda p: p.name,
)
def test_held_out_placements_lie_outside_the_training_range(pool):
    """OOD placement is extrapolation: every OOD value lies beyond every IID one along x."""
    rng = np.random.default_rng(0)
    iid = np.array([pool.sample(rng, "iid") for _ in range(500)])
    ood = np.array([pool.sample(rng, "ood") for _ in range(500)])
    assert pool.band_axis == 0
    assert iid[:, 0].max() < ood[:, 0].min()
    edge = pool.range_for("ood")[0]
    assert np.all(ood[:, 0] >= edge) and np.all(iid[:, 0] < edge)
    # the band is a quarter of the box along x, and the box spans both splits together
    width = pool.high[0] - pool.low[0]
    assert math.isclose(pool.high[0] - edge, width / 4)
    assert iid[:, 0].min() < pool.low[0] + 0.05 * width


def test_ordered_pools_hold_out_their_extremes_and_table_yaw_an_arc():
    for name in ("azimuth", "elevation", "distance", "fovy"):
        pool = CAMERA_POOLS[name]
        iid, ood = pool.values_for("iid"), pool.values_for("ood")
        assert min(ood) < min(iid) and max(ood) > max(iid), name
    specular = APPEARANCE_POOLS["table_specular"]
    assert set(specular.values_for("ood")) == {0.0, 0.8}
    yaws = sorted(round(math.degrees(y)) for y in TABLE_YAW_POOL.values_for("ood"))
    assert yaws == list(range(270, 360, 10))  # one 90-degree arc, not scattered yaws
    # categorical pools keep holding out every 4th value
    assert APPEARANCE_POOLS["wall_texture"].values_for("ood") == (3,)


# ---------------------------------------------------------------------- levels
@pytest.mark.parametrize("level", LEVELS)
def test_each_level_changes_what_it_claims_and_nothing_else(level):
    env = _make_base("stack_cube", level, render=False, seed=0)
    states, placements = [], []
    for _ in range(4):
        env.reset_state()
        states.append(_scene_state(env))
        placements.append(env.body_pose_table("red_cube")[0][:2].copy())
    changed = [any(not np.allclose(s[i], states[0][i]) for s in states[1:]) for i in range(3)]
    expect = {"L0": [False, False, False], "L1": [True, True, False], "L2": [True, True, True]}[
        level
    ]
    assert changed == expect
    # placement is random at every level
    assert not np.allclose(placements[0], placements[1])


def test_at_l1_the_table_turns_under_a_layout_fixed_in_the_world():
    """The paper's L1 turns the table as a visual change: the table body takes the yaw, the
    objects keep the world positions of their slots (as at L0), the expert still succeeds."""
    from dipole_trl.envs.tasks.pick_place import PickSoupEnv

    def target_xy_and_table_yaw(sim, seed):
        sim.reset(seed)
        w, _, _, z = sim.data.xquat[sim._table]
        return sim.data.xpos[sim.body_id("target")][:2].copy(), math.atan2(2 * w * z, 1 - 2 * z * z)

    spread = {}
    for level in ("L0", "L1"):
        sim = PickSoupEnv(level, "iid", render=False, expert=True)
        xy, yaw = zip(*(target_xy_and_table_yaw(sim, seed) for seed in range(30)))
        spread[level] = np.ptp(np.array(xy), axis=0)
        turns = {round(math.degrees(y)) % 360 for y in yaw}
        assert len(turns) == 1 if level == "L0" else len(turns) > 10  # the table does turn
        sim.reset(3)  # the expert grasps at the world slot, on the turned table
        assert any(sim.step(sim.expert_action()) for _ in range(sim.MAX_STEPS))
        sim.close()
    # the target stays in its ~10 cm slot at L1 as at L0 (44 x 48 cm at benchmark
    # version 4, when the layout turned with the table)
    assert np.all(spread["L1"] < 0.12) and np.all(spread["L0"] < 0.12), spread


def test_l2_changes_rendered_extrinsics_and_l1_does_not():
    for level, differs in (("L1", False), ("L2", True)):
        env = _make_base("close_box", level, image_size=32, seed=0)
        first = env.reset()[EXTRINSICS_KEY]
        others = [env.reset()[EXTRINSICS_KEY] for _ in range(3)]
        assert any(not torch.allclose(first, o) for o in others) == differs
        env.close()


def test_ood_episodes_draw_only_held_out_values():
    env = _make_base("stack_cube", "L2", "ood", render=False, seed=3)
    held_yaws = TABLE_YAW_POOL.values_for("ood")
    for _ in range(5):
        env.reset_state()
        assert any(abs(env.table_yaw - y) < 1e-9 for y in held_yaws)
        assert env.camera_pose.azimuth in CAMERA_POOLS["azimuth"].values_for("ood")
        assert env.camera_pose.fovy in CAMERA_POOLS["fovy"].values_for("ood")
        for surface, (_, tint, specular) in env.appearance.surfaces.items():
            assert tint in APPEARANCE_POOLS[f"{surface}_tint"].values_for("ood")
            assert specular in APPEARANCE_POOLS[f"{surface}_specular"].values_for("ood")
        (x, y, _), yaw = env.body_pose_table("red_cube")
        assert env.PLACEMENT.split_of((x, y, yaw)) == "ood"
    iid = _make_base("stack_cube", "L2", "iid", render=False, seed=3)
    for _ in range(5):
        iid.reset_state()
        assert all(abs(iid.table_yaw - y) > 1e-9 for y in held_yaws)
        (x, y, _), yaw = iid.body_pose_table("red_cube")
        assert iid.PLACEMENT.split_of((x, y, yaw)) == "iid"


@pytest.mark.parametrize("split", SPLITS)
def test_scatter_ood_moves_target_and_receptacle_into_the_band_and_keeps_the_clutter(split):
    env = _make_base("pick_soup", "L0", split, render=False, seed=5, variant="scatter")
    edge = env.PLACEMENT.range_for("ood")[0]
    rec_edge = env.RECEPTACLE_PLACEMENT.range_for("ood")[0]
    for _ in range(8):
        env.reset_state()
        target_x = env.body_pose_table("target")[0][0]
        assert (target_x >= edge) == (split == "ood")
        assert (env.receptacle_pose[0] >= rec_edge) == (split == "ood")
        for name, _, _ in env.objects()[1:]:
            assert env.body_pose_table(name)[0][0] < edge  # distractors: training cells


# ---------------------------------------------------------------------- reset states
@pytest.mark.parametrize("task", ALL_TASKS)
def test_reset_states_have_no_interpenetration(task):
    for level in LEVELS:
        env = _make_base(task, level, "iid" if level != "L1" else "ood", render=False, seed=11)
        for _ in range(4):
            env.reset_state()
            assert env.penetrations(tol=0.001) == []
            # the gripper starts free of every contact
            hand_geoms = {env.geom_id(n) for n in ("palm", "wrist", "finger_left", "finger_right")}
            assert not env.touching(hand_geoms)


def test_same_seed_gives_the_same_first_frame():
    a = make_env("stack_cube", "L2", image_size=48, num_points=128, seed=5).reset()
    b = make_env("stack_cube", "L2", image_size=48, num_points=128, seed=5).reset()
    c = make_env("stack_cube", "L2", image_size=48, num_points=128, seed=6).reset()
    assert torch.equal(a[RGB_KEY], b[RGB_KEY]) and torch.equal(a[DEPTH_KEY], b[DEPTH_KEY])
    assert torch.equal(a[POINT_CLOUD_KEY], b[POINT_CLOUD_KEY])
    assert not torch.equal(a[RGB_KEY], c[RGB_KEY])


# ---------------------------------------------------------------------- observations
def test_observation_shapes_and_dtypes():
    td = make_env("close_box", image_size=40, num_points=64, seed=0).reset()
    assert td[RGB_KEY].shape == (3, 40, 40) and td[RGB_KEY].dtype == torch.uint8
    assert td[DEPTH_KEY].shape == (40, 40) and td[DEPTH_KEY].dtype == torch.float32
    assert td[INTRINSICS_KEY].shape == (3, 3) and td[EXTRINSICS_KEY].shape == (4, 4)
    assert td[PROPRIO_KEY].shape == (9,) and td[POINT_CLOUD_KEY].shape == (64, 3)
    assert "success" in make_env("close_box", image_size=32, num_points=16).done_keys


@pytest.mark.parametrize("level", LEVELS)
def test_back_projected_table_surface_is_at_the_table_height(level):
    env = _make_base("close_box", level, "ood", image_size=64, seed=2)
    seg = mujoco.Renderer(env.model, 64, 64)
    seg.enable_segmentation_rendering()
    table = env.geom_id("table_top")
    for _ in range(2):
        td = env.reset()
        seg.update_scene(env.data, camera="front")
        ids = seg.render()
        mask = torch.from_numpy(
            (ids[..., 0] == table) & (ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
        )
        assert mask.sum() > 200
        points = back_project(td[DEPTH_KEY], td[INTRINSICS_KEY], td[EXTRINSICS_KEY])[mask]
        # depth at silhouette edges mixes two surfaces: judge by the median and the bulk
        err = (points[:, 2] - TABLE_HEIGHT).abs()
        assert err.median() < 1e-3 and (err < 5e-3).float().mean() > 0.97
    seg.close()
    env.close()


def test_point_cloud_lies_in_the_workspace():
    env = make_env("stack_cube", "L2", image_size=64, num_points=256, seed=1)
    low, high = (torch.tensor(b) for b in env.base_env.WORKSPACE)
    pc = env.reset()[POINT_CLOUD_KEY]
    assert torch.all(pc >= low - 1e-5) and torch.all(pc <= high + 1e-5)
    assert (pc[:, 2] > TABLE_HEIGHT + 0.01).any()  # objects stand above the table


def _pixels_of(points, intrinsics, extrinsics):
    """World points -> their (row, column) in the OpenGL camera of ``extrinsics``."""
    cam = (
        torch.linalg.inv(extrinsics.double())
        @ torch.cat([points.double(), torch.ones(len(points), 1, dtype=torch.float64)], -1).T
    ).T
    depth = -cam[:, 2]
    u = intrinsics[0, 2] + intrinsics[0, 0] * cam[:, 0] / depth
    v = intrinsics[1, 2] - intrinsics[1, 1] * cam[:, 1] / depth
    return v.round().long(), u.round().long()


@pytest.mark.parametrize("level", ["L0", "L2"])
def test_point_colours_are_the_rgb_of_their_pixels(level):
    env = make_env("stack_cube", level, "ood", image_size=64, num_points=256, seed=1)
    td = env.reset()
    points, colours = td[POINT_CLOUD_KEY], td[POINT_COLOR_KEY]
    assert colours.shape == (256, 3) and colours.dtype == torch.float32
    assert colours.min() >= 0.0 and colours.max() <= 1.0
    assert env.observation_spec[POINT_COLOR_KEY].shape == (256, 3)
    row, col = _pixels_of(points, td[INTRINSICS_KEY], td[EXTRINSICS_KEY])
    pixel_rgb = td[RGB_KEY][:, row, col].T.float() / 255.0
    assert torch.equal(colours, pixel_rgb)  # the same FPS index picks point and colour
    # and the colour is that of the object the point lies on
    sim = env.base_env
    for body, channel in (("red_cube", 0), ("green_cube", 1)):
        centre = torch.as_tensor(sim.data.xpos[sim.body_id(body)], dtype=torch.float32)
        on = (points - centre).norm(dim=-1) < 0.03
        assert on.sum() >= 3, body
        mean = colours[on].mean(0)
        others = [c for c in range(3) if c != channel]
        assert all(mean[channel] > mean[c] + 0.1 for c in others), (body, mean)


def test_gripper_tracks_the_absolute_action():
    env = _make_base("stack_cube", render=False, seed=0)
    env.reset_state()
    target = env.table_to_world((0.1, 0.05, 0.2))
    yaw = 0.5
    action = np.concatenate([target, [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)], [0.02, 0.02]])
    for _ in range(15):
        env.step_state(action)
    proprio = env.proprio()
    assert np.linalg.norm(proprio[:3] - target) < 0.01
    assert abs(abs(np.dot(proprio[3:7], action[3:7])) - 1) < 1e-3
    assert np.allclose(proprio[7:], 0.02, atol=2e-3)


def test_a_far_action_is_approached_at_the_arm_speed_limit():
    env = _make_base("stack_cube", render=False, seed=0)
    env.reset_state()
    start = env.data.mocap_pos[env._mocap].copy()
    target = start + np.array([0.3, -0.3, -0.2])
    yaw = 2.0
    action = np.concatenate([target, [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)], [0.02, 0.02]])
    env.step_state(action)
    moved = env.data.mocap_pos[env._mocap] - start
    assert np.linalg.norm(moved) == pytest.approx(env.MAX_TRANSLATION, rel=1e-9)
    assert np.allclose(
        moved / np.linalg.norm(moved), (target - start) / np.linalg.norm(target - start)
    )
    quat = env.data.mocap_quat[env._mocap]
    assert quat[3] > 0 and 2 * math.acos(quat[0]) == pytest.approx(env.MAX_ROTATION, rel=1e-6)
    steps = math.ceil(np.linalg.norm(target - start) / env.MAX_TRANSLATION)
    for _ in range(steps - 1):
        env.step_state(action)
    assert np.allclose(env.data.mocap_pos[env._mocap], target, atol=1e-9)
    assert np.allclose(env.data.mocap_quat[env._mocap], action[3:7], atol=1e-9)


@pytest.mark.parametrize(
    "task, level", [("close_box", "L0"), ("pick_soup", "L2"), ("stack_cube", "L1")]
)
def test_the_speed_limit_leaves_the_experts_untouched(task, level):
    """Every expert moves slower than the arm's limit, so its actions are executed as given."""
    env = _make_base(task, level, render=False, expert=True, seed=3)
    env.reset_state()
    for _ in range(env.MAX_STEPS):
        action = env.expert_action().astype(np.float64)
        env.step_state(action)
        assert np.allclose(env.data.mocap_pos[env._mocap], action[:3], atol=1e-6)
        q = action[3:7] / np.linalg.norm(action[3:7])
        assert abs(abs(np.dot(env.data.mocap_quat[env._mocap], q)) - 1) < 1e-9


def test_pick_tasks_jitter_the_home_and_keep_each_seeds_layout():
    """Pick-and-place tasks (benchmark version 3) start the hand from a home drawn per
    episode inside HOME_JITTER; the draw has its own stream, so layouts are unchanged."""
    from dipole_trl.envs.make import benchmark_version_of
    from dipole_trl.envs.tasks.close_box import CloseBoxEnv
    from dipole_trl.envs.tasks.pick_place import PickSoupEnv

    sim = PickSoupEnv("L0", "iid", render=False)
    homes, layouts = [], []
    for seed in range(40):
        sim.reset(seed)
        homes.append(sim.data.mocap_pos[sim._mocap].copy())
        layouts.append(sim.body_pose_table("target")[0])
    homes = np.array(homes)
    centre = np.array([*sim.HOME[:2], sim.HOME[2] + TABLE_HEIGHT])
    jitter = np.array(sim.HOME_JITTER)
    assert np.all(np.abs(homes - centre) <= jitter + 1e-9)
    # the draws fill the box: each axis spans most of its width, and differ per seed
    assert np.all(homes.max(0) - homes.min(0) > 1.5 * jitter)
    assert sim.BENCHMARK_VERSION == 5 and benchmark_version_of("pick_soup") == 5
    # L0 episodes are those of version 4 (the table turns under the slots from L1 on)
    assert benchmark_version_of("pick_soup", "L0") == 4
    assert benchmark_version_of("pick_soup", "L1") == 5
    sim.HOME_JITTER = (0.0, 0.0, 0.0)  # the fixed home of version 2: the same layouts
    for seed in range(5):
        sim.reset(seed)
        assert np.allclose(sim.data.mocap_pos[sim._mocap], centre)
        assert np.allclose(sim.body_pose_table("target")[0], layouts[seed], atol=1e-6)
    sim.close()
    box = CloseBoxEnv("L0", "iid", render=False)
    box.reset(0)
    assert np.allclose(box.data.mocap_pos[box._mocap], centre) and box.BENCHMARK_VERSION == 3
    assert benchmark_version_of("close_box", "L0") == 2
    box.close()


# ---------------------------------------------------------------------- specs, batching
def test_check_env_specs_single_and_serial():
    check_env_specs(make_env("close_box", "L1", image_size=32, num_points=64, seed=0))
    check_env_specs(make_env("pick_juice", "L2", image_size=32, num_points=64, seed=0, expert=True))
    factory = functools.partial(make_env, "stack_cube", "L2", "ood", image_size=32, num_points=64)
    serial = SerialEnv(2, factory)
    serial.set_seed(0)
    check_env_specs(serial)
    serial.close()


def test_check_env_specs_parallel():
    factory = functools.partial(make_env, "close_box", "L0", image_size=32, num_points=64)
    env = ParallelEnv(2, factory)
    try:
        env.set_seed(0)
        check_env_specs(env)
        rollout = env.rollout(3)
        assert rollout[POINT_CLOUD_KEY].shape == (2, 3, 64, 3)
    finally:
        env.close()


# ---------------------------------------------------------------------- experts
def _run_expert(env) -> bool:
    env.reset_state()
    for _ in range(env.MAX_STEPS):
        success, truncated = env.step_state(env.expert_action())
        if success or truncated:
            return success
    return False


@pytest.mark.parametrize("task", ALL_TASKS)
def test_expert_succeeds_on_a_seeded_subset(task):
    for level, split in (("L0", "iid"), ("L1", "ood"), ("L2", "iid")):
        env = _make_base(task, level, split, render=False, expert=True, seed=123)
        assert all(_run_expert(env) for _ in range(2)), (task, level, split)


def test_expert_action_through_torchrl_rollout_succeeds():
    env = make_env("close_box", image_size=32, num_points=32, seed=4, expert=True)

    def policy(td):
        td["action"] = td["expert_action"]
        return td

    rollout = env.rollout(env.base_env.MAX_STEPS, policy)
    assert rollout["next", "success"][-1].item()
    assert rollout["next", "done"][-1].item()


# ---------------------------------------------------------------------- zero-shot variants
@pytest.mark.parametrize("variant", ["bowl", "cup", "drawer"])
def test_receptacle_variants_replace_the_basket_and_the_expert_still_succeeds(variant):
    env = _make_base("pick_soup", variant=variant, render=False, expert=True, seed=7)
    names = {env.model.geom(i).name for i in range(env.model.ngeom)}
    assert "receptacle_front" not in names or variant == "drawer"
    assert env.receptacle.kind == variant
    env.reset_state()
    assert env.penetrations(tol=0.001) == []
    assert _run_expert(env)


def test_light_variant_cycles_the_light_colour():
    env = _make_base("close_box", variant="light", image_size=32, seed=0)
    env.reset()
    colours = []
    for _ in range(3):
        env.step_state(env.proprio()[:9])
        colours.append(env.model.light_diffuse[0].copy())
    assert not np.allclose(colours[0], colours[1]) and not np.allclose(colours[1], colours[2])
    plain = _make_base("close_box", image_size=32, seed=0)
    plain.reset()
    before = plain.model.light_diffuse[0].copy()
    plain.step_state(plain.proprio()[:9])
    assert np.allclose(before, plain.model.light_diffuse[0])


@pytest.mark.parametrize("task", ["close_box", "stack_cube", "pick_tomato"])
def test_unseen_region_places_the_main_object_outside_the_training_region(task):
    env = _make_base(task, variant="unseen_region", render=False, expert=True, seed=0)
    body = {"close_box": "box", "stack_cube": "red_cube"}.get(task, "target")
    high_y = env.PLACEMENT.high[1]
    for _ in range(3):
        env.reset_state()
        assert env.body_pose_table(body)[0][1] > high_y
    assert _run_expert(env)


# ---------------------------------------------------------------------- blind baseline
@pytest.mark.parametrize("task", ["close_box", "stack_cube"])
def test_blind_replay_of_the_mean_demonstration_mostly_fails(task):
    """Placement is wide enough that replaying the mean demonstration open loop fails."""
    from dipole_trl.evaluation import EvalCase, run_suite
    from dipole_trl.evaluation.benchmark_table import expert_demonstrations

    demos = expert_demonstrations(task, "L0", 12)
    rows = run_suite(
        None,
        [EvalCase(task, "L0", "iid", trials=12)],
        baselines=["blind"],
        demonstrations=demos,
        num_envs=4,
        progress=False,
    )
    assert rows[0]["trials"] == 12 and rows[0]["success_rate"] <= 0.25


def _thrash_success(env, low, high, hold: int, episodes: int) -> float:
    """Actions at random corners of ``[low, high]``, each held ``hold`` steps."""
    rng = np.random.default_rng(0)
    wins = 0
    for _ in range(episodes):
        env.reset_state()
        for t in range(env.MAX_STEPS):
            if t % hold == 0:
                action = np.where(rng.random(9) < 0.5, low, high)
            success, truncated = env.step_state(action)
            if success or truncated:
                break
        wins += success
    return wins / episodes


def test_thrashing_through_the_action_range_does_not_close_the_lid():
    """What an untrained network emits (chunks at the corners of the demonstrations' action
    range) closes the lid only when the arm may jump: with the speed limit it must aim."""
    env = _make_base("close_box", render=False, expert=True, seed=0)
    actions = []
    for _ in range(8):
        env.reset_state()
        for _ in range(env.MAX_STEPS):
            actions.append(env.expert_action())
            if any(env.step_state(actions[-1])):
                break
    low, high = np.min(actions, axis=0), np.max(actions, axis=0)
    for hold in (1, 8):  # every step, or once per executed chunk
        assert _thrash_success(env, low, high, hold, episodes=15) <= 0.2, hold
    env.MAX_TRANSLATION = env.MAX_ROTATION = 10.0  # no limit: the same thrashing succeeds
    assert _thrash_success(env, low, high, hold=1, episodes=15) >= 0.7


@pytest.mark.slow
@pytest.mark.parametrize("task", ALL_TASKS)
def test_expert_reaches_95_percent_over_50_episodes(task):
    """The docs/benchmark.md criterion, per level and split (minutes: marked slow)."""
    from dipole_trl.evaluation import make_cases, run_suite

    cases = make_cases(task, list(LEVELS), splits=list(SPLITS), trials=50)
    for r in run_suite(None, cases, baselines=["expert"], num_envs=10, progress=False):
        assert r["success_rate"] >= 0.95, r
