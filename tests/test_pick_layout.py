"""Benchmark v4's pick layouts: every object in its slot, OOD in the band, no overlap, seeded."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from dipole_trl.envs import make_base_env
from dipole_trl.envs.randomization import Slot
from dipole_trl.envs.receptacles import RECEPTACLES
from dipole_trl.envs.tasks.pick_place import OBJECT_SLOTS, PICK_TASKS, RECEPTACLE_SLOT, SHAPES

EPISODES = 6


def _layouts(task: str, split: str, variant: str | None = None, seed: int = 7):
    env = make_base_env(task, "L0", split, render=False, seed=seed, variant=variant)
    out = []
    for _ in range(EPISODES):
        env.reset_state()
        objects = {
            name: (env.body_pose_table(name)[0][:2].copy(), SHAPES[shape].radius)
            for name, shape, _ in env.objects()
        }
        out.append((objects, np.array(env.receptacle_pose[:2]), env.objects()))
    env.close()
    return out


@pytest.mark.parametrize("task", sorted(PICK_TASKS))
@pytest.mark.parametrize("split", ["iid", "ood"])
def test_every_object_stays_in_its_slot_and_ood_moves_only_target_and_basket(task, split):
    slots = PICK_TASKS[task].OBJECT_SLOTS
    for objects, receptacle, names in _layouts(task, split):
        for (name, _, _), slot in zip(names, slots, strict=True):
            expected = split if name == "target" else "iid"  # distractors stay in their slots
            assert slot.split_of(objects[name][0], tol=1e-3) == expected, (name, objects[name])
        assert RECEPTACLE_SLOT.split_of(receptacle, tol=1e-3) == split


@pytest.mark.parametrize("task", ["pick_soup", "pick_butter"])
@pytest.mark.parametrize("variant", [None, "shuffled"])
def test_no_two_objects_overlap(task, variant):
    basket = RECEPTACLES["basket"].radius
    for objects, receptacle, _ in _layouts(task, "ood", variant):
        for (p, r), (q, s) in itertools.combinations(list(objects.values()), 2):
            assert np.linalg.norm(p - q) >= r + s, (p, q)
        for p, r in objects.values():
            assert np.linalg.norm(p - receptacle) >= r + basket, (p, receptacle)


def test_shuffled_permutes_the_objects_among_the_same_slots():
    seen_target_slots = set()
    for objects, _, names in _layouts("pick_soup", "iid", "shuffled", seed=3):
        slots_used = []
        for name, _, _ in names:
            slot = [k for k, s in enumerate(OBJECT_SLOTS) if s.split_of(objects[name][0], 1e-3)]
            assert len(slot) == 1, (name, objects[name])
            slots_used.append(slot[0])
        assert sorted(slots_used) == list(range(len(OBJECT_SLOTS)))  # one object a slot
        seen_target_slots.add(slots_used[0])
    assert len(seen_target_slots) >= 3  # the target does not keep one slot


def test_a_fixed_seed_gives_the_same_layout_and_another_seed_another():
    a, b = _layouts("pick_tomato", "iid", seed=11), _layouts("pick_tomato", "iid", seed=11)
    c = _layouts("pick_tomato", "iid", seed=12)
    for (oa, ra, _), (ob, rb, _) in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra, rb)
        for name in oa:
            np.testing.assert_array_equal(oa[name][0], ob[name][0])
    assert not np.allclose(a[0][0]["target"][0], c[0][0]["target"][0])


def test_scatter_spreads_the_target_over_the_whole_table():
    xs = np.array([o["target"][0] for o, _, _ in _layouts("pick_soup", "iid", "scatter")])
    assert not all(OBJECT_SLOTS[0].split_of(x) for x in xs)  # leaves the slot
    assert np.ptp(xs[:, 0]) > 0.15


def test_slot_bounds_put_the_band_beside_the_square():
    slot = Slot((0.0, 0.0), 0.05, side="+x", band=0.04)
    low, high = slot.bounds("ood")
    np.testing.assert_allclose(low, [0.05, -0.05])
    np.testing.assert_allclose(high, [0.09, 0.05])
    assert slot.split_of((0.07, 0.0)) == "ood" and slot.split_of((0.2, 0.0)) is None
