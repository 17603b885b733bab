"""The geometry the networks and the transforms share: one function each, used by both."""

from __future__ import annotations

import doctest

import pytest
import torch
from tensordict import TensorDict

from dipole_trl import geometry
from dipole_trl.keys import RGB_KEY
from dipole_trl.modules.crop import ImageCrop
from dipole_trl.transforms import RandomCrop, back_project


def test_docstring_examples_run():
    failed, attempted = doctest.testmod(geometry, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert attempted > 0 and failed == 0


def test_the_transforms_show_the_same_back_projection():
    from dipole_trl.transforms.point_cloud import back_project as from_point_cloud

    assert back_project is from_point_cloud is geometry.back_project


def test_the_policy_crop_and_the_transform_cut_the_same_centre_window():
    images = torch.randint(0, 255, (3, 2, 3, 20, 24), dtype=torch.uint8)
    policy_crop, _ = ImageCrop(16).eval()(images)
    transform = RandomCrop(16, 16, in_keys=[RGB_KEY]).eval()
    transformed = transform(TensorDict({RGB_KEY: images}, batch_size=[3]))[RGB_KEY]
    assert torch.equal(policy_crop, transformed)
    assert torch.equal(policy_crop, images[..., 2:18, 4:20])


def test_a_crop_larger_than_the_image_is_refused_by_size():
    with pytest.raises(ValueError, match="crop: got images of 8 x 8, expected at least 9 x 4"):
        geometry.crop_windows(1, (8, 8), (9, 4), random=False)


def test_a_camera_of_another_batch_is_refused_by_name():
    with pytest.raises(
        ValueError, match=r"intrinsics: got shape \[2, 3, 3\], expected \[3, 3, 3\]"
    ):
        geometry.back_project(torch.ones(3, 4, 4), torch.eye(3).expand(2, 3, 3), torch.eye(4))
