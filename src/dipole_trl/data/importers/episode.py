"""One foreign episode -> one dipole_trl episode: the checks and the conversion importers share.

Every importer reads its format's arrays for an episode (actions ``[L, Da]``,
proprioception ``[L, Dp]``, colour frames ``[L, H, W, 3]``, optionally depth frames
``[L, V, H, W]`` of ``V`` cameras with their intrinsics and camera-to-world extrinsics)
and hands them to :func:`make_episode`, which runs the same
:class:`~dipole_trl.transforms.CameraPipeline` as the deployment runner on every step::

    TensorDict [L]
    ├── ("observation", "rgb")          uint8    [L, 3, S, S]  centre square, INTER_AREA
    ├── ("observation", "point_cloud")  float32  [L, N, 3]     only with depth + cameras
    ├── ("observation", "intrinsics")   float32  [L, 3, 3]     of the stored image
    ├── ("observation", "extrinsics")   float32  [L, 4, 4]     camera-to-world, its camera
    ├── ("observation", "proprio")      float32  [L, Dp]
    └── "action"                        float32  [L, Da]

The point sampler of episode ``e`` is seeded with ``seed + e``, so a resumed import
writes the same points as an uninterrupted one.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey

from dipole_trl.data.metadata import key_name, read_metadata
from dipole_trl.keys import (
    ACTION_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    POINT_CLOUD_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)
from dipole_trl.transforms.frame_ops import square_resize
from dipole_trl.transforms.real_camera import CameraPipeline

__all__ = [
    "DatasetImportError",
    "add_suite_arguments",
    "check_finite",
    "check_policy_inputs",
    "make_episode",
    "suite_metadata",
]


class DatasetImportError(ValueError):
    """A source dataset that cannot be imported; the message names file, episode and key."""


def check_finite(values: np.ndarray, where: str) -> None:
    """Raises :class:`DatasetImportError` at the first step holding NaN or inf, or when the
    values are not numbers at all (strings, objects), naming ``where`` and the dtype."""
    values = np.asarray(values)
    if not (np.issubdtype(values.dtype, np.number) or values.dtype == np.bool_):
        raise DatasetImportError(
            f"{where}: got dtype {values.dtype} (e.g. {values.reshape(-1)[:3].tolist()}), "
            "expected numbers (float or int)"
        )
    flat = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    bad = ~np.isfinite(flat).all(-1)
    if bad.any():
        step = int(np.nonzero(bad)[0][0])
        raise DatasetImportError(
            f"{where}: not finite (NaN or inf) at step {step} of {len(values)}: "
            f"{flat[step].tolist()[:12]}; expected finite values"
        )


def make_episode(
    *,
    actions: np.ndarray,
    proprio: np.ndarray,
    rgb: Sequence[np.ndarray] | np.ndarray,
    pipeline: CameraPipeline,
    depth: np.ndarray | None = None,
    intrinsics: np.ndarray | None = None,
    extrinsics: np.ndarray | None = None,
    seed: int | None = None,
) -> TensorDict:
    """Builds the episode tensordict of the module docstring.

    Keyword Args:
        actions: ``[L, Da]``.
        proprio: ``[L, Dp]``.
        rgb: ``L`` uint8 ``[H, W, 3]`` frames of the camera the policy sees.
        pipeline: the camera pipeline (image size, points, workspace, lens, holes).
        depth: ``[L, V, H, W]`` metres of ``V`` cameras (``None``: RGB only).
        intrinsics, extrinsics: ``[V, 3, 3]`` / ``[V, 4, 4]`` (fixed cameras) or
            ``[L, V, ...]`` (per step); camera ``pipeline.rgb_camera`` is the RGB's.
        seed: seeds the point sampler for this episode.
    """
    length = len(actions)
    images, points = [], []
    has_camera = intrinsics is not None and extrinsics is not None
    k_all = None if intrinsics is None else np.asarray(intrinsics, np.float64)
    e_all = None if extrinsics is None else np.asarray(extrinsics, np.float64)
    if k_all is not None and k_all.ndim == 3:
        k_all = np.broadcast_to(k_all, (length, *k_all.shape))
    if e_all is not None and e_all.ndim == 3:
        e_all = np.broadcast_to(e_all, (length, *e_all.shape))
    if seed is not None:
        pipeline.seed = seed
        pipeline.reset_generator()
    k_rgb = []
    for t in range(length):
        if depth is not None:
            frames = np.asarray(rgb[t])[None].repeat(depth.shape[1], 0)
            image, cloud = pipeline(frames, depth[t], k_all[t], e_all[t])
            points.append(cloud)
        else:
            image = pipeline.image(rgb[t])
        images.append(image)
        if has_camera:
            k_rgb.append(
                square_resize(rgb[t], pipeline.image_size, k_all[t][pipeline.rgb_camera])[1]
            )
    entries: dict[NestedKey, torch.Tensor] = {
        RGB_KEY: torch.stack(images),
        PROPRIO_KEY: torch.as_tensor(np.asarray(proprio), dtype=torch.float32),
        ACTION_KEY: torch.as_tensor(np.asarray(actions), dtype=torch.float32),
    }
    if points:
        entries[POINT_CLOUD_KEY] = torch.stack(points).float()
    if has_camera:
        entries[INTRINSICS_KEY] = torch.from_numpy(np.stack(k_rgb)).float()
        entries[EXTRINSICS_KEY] = torch.from_numpy(
            np.ascontiguousarray(e_all[:, pipeline.rgb_camera])
        ).float()
    return TensorDict(entries, [length])


def check_policy_inputs(policy, root: str | os.PathLike) -> None:
    """Refuses a dataset that lacks an observation the policy reads, naming both.

    An RGB-only import (a robomimic file without depth, a LeRobot dataset without depth
    video) has no ``("observation", "point_cloud")``: ``pc_dp3`` and the DIPOLE models
    cannot train on it.

    Args:
        policy: a :class:`~dipole_trl.policy.DiffusionPolicy` (anything with ``in_keys``).
        root: the dataset directory.

    Raises:
        ValueError: the message names the dataset, the missing keys and the reason the
            importer recorded.

    Examples:
        >>> # check_policy_inputs(make_policy("pc_dp3", ...), "datasets/lift_rgb")
        >>> # ValueError: datasets/lift_rgb: the policy reads observation.point_cloud ...
    """
    meta = read_metadata(root)
    stored = set(meta["keys"])
    missing = [key_name(k) for k in policy.in_keys if key_name(k) not in stored]
    if missing:
        why = meta.get("info", {}).get("point_cloud")
        raise ValueError(
            f"{root}: the policy reads {missing}, which the dataset does not hold (it holds "
            f"{sorted(stored)})" + (f"; {why}" if why else "")
        )


def read_camera_info(info: Mapping, camera: str, where: str) -> tuple[np.ndarray, np.ndarray]:
    """``{camera: {"intrinsics": 3x3, "extrinsics": 4x4}}`` -> the two arrays, checked."""
    if camera not in info:
        raise DatasetImportError(
            f"{where}: no intrinsics / extrinsics for camera {camera!r}; camera info holds "
            f"{sorted(info)}"
        )
    entry = info[camera]
    out = []
    for name, shape in (("intrinsics", (3, 3)), ("extrinsics", (4, 4))):
        if name not in entry:
            raise DatasetImportError(
                f"{where}: camera {camera!r} has no {name!r}; it holds {sorted(entry)}"
            )
        value = np.asarray(entry[name], dtype=np.float64)
        if value.shape != shape or not np.isfinite(value).all():
            raise DatasetImportError(
                f"{where}: camera {camera!r} {name}: got shape {list(value.shape)}, expected "
                f"a finite {shape[0]}x{shape[1]} matrix"
            )
        out.append(value)
    return out[0], out[1]


def source_path(src: str | os.PathLike) -> str:
    return str(Path(src).resolve())


def parse_workspace(text: str | None):
    """The importers' ``--workspace x0,y0,z0,x1,y1,z1`` flag: ``((x0, y0, z0), (x1, y1, z1))``."""
    if not text:
        return None
    v = [float(x) for x in text.split(",")]
    if len(v) != 6:
        raise argparse.ArgumentTypeError(f"--workspace: got {text!r}, expected x0,y0,z0,x1,y1,z1")
    return (v[:3], v[3:])


def suite_metadata(
    task: str | None,
    level: str = "L0",
    *,
    action_dim: int,
    proprio_dim: int,
    where: str,
) -> dict:
    """The metadata ``info`` that marks an import as recorded in a simulator of this library.

    ``python -m dipole_trl.train --dataset DIR`` evaluates such a dataset in ``task`` at
    ``level`` after training, as it does the benchmark's own; a dataset without it is
    validated on held-out episodes only. The task must exist and its action and
    proprioception sizes must be the data's.

    Args:
        task: a task of :func:`dipole_trl.envs.make_env` (``"close_box"``,
            ``"metaworld/box-close"``), or ``None``: no simulator (returns ``{}``).
        level: the level the data was recorded at.

    Keyword Args:
        action_dim, proprio_dim: the data's sizes.
        where: the source, for the error message.

    Raises:
        DatasetImportError: an unknown task or level, or sizes that are not the task's
            (both named).

    Examples:
        >>> suite_metadata("close_box", "L1", action_dim=9, proprio_dim=9, where="demo.hdf5")
        {'task': 'close_box', 'level': 'L1', 'variant': None, 'benchmark_version': 3}
        >>> suite_metadata(None, action_dim=7, proprio_dim=8, where="demo.hdf5")
        {}
    """
    if not task:
        return {}
    from dipole_trl.envs.make import benchmark_version_of, check_task_sizes  # mujoco
    from dipole_trl.envs.randomization import check_level

    try:
        check_level(level)
        check_task_sizes(task, int(action_dim), int(proprio_dim))
    except (ValueError, ImportError) as err:
        raise DatasetImportError(
            f"{where}: --task {task} --level {level}: {err}; import it without --task "
            "(validation only) or name the task it was recorded in"
        ) from None
    return {
        "task": task,
        "level": level,
        "variant": None,
        "benchmark_version": benchmark_version_of(task, level),
    }


def add_suite_arguments(parser: argparse.ArgumentParser) -> None:
    """The importers' ``--task`` / ``--level`` flags (:func:`suite_metadata`)."""
    parser.add_argument(
        "--task",
        default=None,
        help="the simulator task the data was recorded in (close_box, metaworld/box-close, ...): "
        "training then evaluates there; default: none, validation on held-out episodes only",
    )
    parser.add_argument("--level", default="L0", help="the task's level (with --task)")
