"""Imports robomimic HDF5 datasets into a demonstration dataset.

The file is read and checked by :mod:`~dipole_trl.data.importers.robomimic_layout`
(which draws robomimic's layout); this module maps it to the policy's keys and writes it.

Mapped to keys.py: the image of ``camera`` (flipped upright) -> ``RGB_KEY`` through
:class:`~dipole_trl.transforms.CameraPipeline`; the depths of the cameras, with their
``camera_info``, -> one fused ``POINT_CLOUD_KEY`` (the same
:func:`~dipole_trl.transforms.depth_to_point_cloud` as the simulator); the named proprio
keys concatenated in order -> ``PROPRIO_KEY``; ``actions`` -> ``ACTION_KEY``. Demos are
sorted numerically (``demo_10`` after ``demo_9``); ``mask/<filter>`` become the
dataset's ``info["splits"]`` (episode indices). Without depth the import is RGB-only and
``info["point_cloud"]`` says why.

Every demo is checked before the first step is written; an interrupted import resumes.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from dipole_trl.data.importers.episode import (
    DatasetImportError,
    add_suite_arguments,
    make_episode,
    parse_workspace,
    source_path,
    suite_metadata,
)
from dipole_trl.data.importers.robomimic_layout import (
    camera_names,
    check_demo,
    demo_names,
    depth_frames,
    open_file,
)
from dipole_trl.data.writer import DemonstrationWriter
from dipole_trl.transforms.real_camera import CameraPipeline, HoleFilling

__all__ = ["DEFAULT_PROPRIO", "import_robomimic", "main"]

logger = logging.getLogger(__name__)

DEFAULT_PROPRIO: tuple[str, ...] = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
"""robosuite's end-effector position (3), quaternion (4) and finger positions (2)."""


def import_robomimic(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    *,
    cameras: Sequence[str] | None = None,
    proprio: Sequence[str] = DEFAULT_PROPRIO,
    depth: bool | None = None,
    image_size: int | None = None,
    num_points: int = 4096,
    workspace=None,
    flip: bool = True,
    convention: str = "opencv",
    depth_scale: float = 1.0,
    hole_filling: HoleFilling = "none",
    filter_key: str | None = None,
    task: str | None = None,
    level: str = "L0",
    seed: int = 42,
    progress: bool = True,
) -> int:
    """Imports a robomimic HDF5 file into the dataset directory ``dst``.

    Args:
        src: the ``.hdf5`` file.
        dst: the dataset directory (created, or resumed after an interruption).

    Keyword Args:
        cameras: robomimic camera names (``agentview``, ``sideview``); the first one's
            image is the policy's, all their depths are fused. ``camera_info`` holds one
            pose per demo, so fuse fixed cameras only (not ``robot0_eye_in_hand``).
            Default: the first ``<camera>_image`` of the first demo in sorted order.
        proprio: obs keys concatenated into the proprioception, in this order.
        depth: ``True`` requires ``<camera>_depth`` and ``camera_info``; ``False``
            imports RGB-only; ``None`` (default) uses depth when the file has it.
        image_size: side of the stored square images (default: the file's smaller side).
        num_points: points per fused cloud.
        workspace: world-frame crop box ``(low_xyz, high_xyz)`` of the points.
        flip: turn images and depth upright (robomimic stores OpenGL's bottom-up rows).
        convention: camera axes of the extrinsics: ``"opencv"`` (robosuite's
            ``get_camera_extrinsic_matrix``) or ``"opengl"``.
        depth_scale: metres per stored depth unit.
        hole_filling: :func:`~dipole_trl.transforms.fill_depth_holes` method.
        filter_key: import only the demos of ``mask/<filter_key>``.
        task, level: the simulator task the data was recorded in, if any
            (:func:`~dipole_trl.data.importers.episode.suite_metadata`): training then
            evaluates there.
        seed: seeds the point sampler (episode ``e`` uses ``seed + e``).
        progress: a tqdm bar over demos.

    Returns:
        The number of episodes in ``dst``.

    Raises:
        DatasetImportError: not a robomimic file, a missing camera or key, a length
            mismatch, NaN actions or proprio, a depth frame of another size than its image,
            missing intrinsics; named by file, demo and key. Nothing is written then.

    Examples:
        >>> # import_robomimic("lift/ph/image_depth.hdf5", "datasets/lift", cameras=["agentview"])
        >>> # python -m dipole_trl.data.import_robomimic lift/ph/image_depth.hdf5 datasets/lift
    """
    with open_file(src) as f:
        names = demo_names(f, src)
        splits = {}
        if "mask" in f:
            for key in f["mask"].keys():
                members = {
                    m.decode() if isinstance(m, bytes) else str(m) for m in f["mask"][key][()]
                }
                unknown = sorted(members - set(names))
                if unknown:
                    raise DatasetImportError(
                        f"{src}: mask/{key} names demos that do not exist: {unknown[:5]}"
                    )
                splits[key] = members
        if filter_key is not None:
            if filter_key not in splits:
                raise DatasetImportError(
                    f"{src}: no mask/{filter_key}; the file's filters are {sorted(splits)}"
                )
            names = [n for n in names if n in splits[filter_key]]
        obs0 = f["data"][names[0]].get("obs")
        found = camera_names(obs0) if obs0 is not None else []
        cameras = list(cameras) if cameras else found[:1]
        if not cameras or any(c not in found for c in cameras):
            raise DatasetImportError(
                f"{src}: data/{names[0]}/obs: camera(s) {cameras or '(none)'} asked, the file has "
                f"images of {found} (keys <camera>_image)"
            )
        has_depth = all(f"{c}_depth" in obs0 for c in cameras)
        use_depth = has_depth if depth is None else bool(depth)
        checked = [check_demo(f, src, n, cameras, proprio, use_depth) for n in names]
        h, w = f["data"][names[0]]["obs"][f"{cameras[0]}_image"].shape[1:3]
        size = int(image_size or min(h, w))
        info = {
            "source": source_path(src),
            "source_format": "robomimic hdf5",
            "cameras": cameras,
            "proprio_keys": list(proprio),
            "image_size": size,
            "num_points": num_points if use_depth else None,
            "convention": convention,
            "hole_filling": hole_filling,
            "workspace": None if workspace is None else [list(map(float, b)) for b in workspace],
            "splits": {
                k: [i for i, n in enumerate(names) if n in members] for k, members in splits.items()
            },
            "point_cloud": (
                f"fused from the depth of {cameras}"
                if use_depth
                else f"none: {src} has no {cameras[0]}_depth / camera_info (RGB-only import)"
            ),
        }
        demo0 = f["data"][names[0]]
        info.update(
            suite_metadata(
                task,
                level,
                action_dim=demo0["actions"].shape[1],
                proprio_dim=sum(
                    int(np.prod(demo0["obs"][k].shape[1:])) for k in proprio
                ),
                where=str(src),
            )
        )
        try:
            env_args = json.loads(f["data"].attrs.get("env_args", "{}"))
            info["env_name"] = env_args.get("env_name")
        except (TypeError, ValueError):
            pass
        pipeline = CameraPipeline(
            size,
            num_points,
            workspace=workspace,
            hole_filling=hole_filling,
            convention=convention,  # type: ignore[arg-type]
        )
        capacity = sum(c["length"] for c in checked)
        with DemonstrationWriter(dst, metadata=info, capacity=capacity) as writer:
            first = writer.num_episodes
            if first:
                logger.info("%s: resuming the import at demo %d of %d", dst, first, len(names))
            for e in tqdm(
                range(first, len(names)),
                desc=f"import {Path(src).name}",
                unit="demo",
                disable=not progress,
                initial=first,
                total=len(names),
            ):
                demo = f["data"][names[e]]
                obs = demo["obs"]
                rgb = np.asarray(obs[f"{cameras[0]}_image"][()])
                d = None
                if use_depth:
                    d = np.stack([depth_frames(obs[f"{c}_depth"]) for c in cameras], 1)
                    d = d.astype(np.float32) * np.float32(depth_scale)
                if flip:
                    rgb = rgb[:, ::-1]
                    d = None if d is None else d[:, :, ::-1]
                proprio_values = np.concatenate(
                    [
                        np.asarray(obs[k][()], np.float64).reshape(checked[e]["length"], -1)
                        for k in proprio
                    ],
                    axis=1,
                )
                episode = make_episode(
                    actions=demo["actions"][()],
                    proprio=proprio_values,
                    rgb=np.ascontiguousarray(rgb),
                    pipeline=pipeline,
                    depth=None if d is None else np.ascontiguousarray(d),
                    intrinsics=checked[e].get("intrinsics"),
                    extrinsics=checked[e].get("extrinsics"),
                    seed=seed + e,
                )
                writer.add_episode(episode, info={"source_episode": names[e]})
            return writer.num_episodes


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m dipole_trl.data.import_robomimic SRC.hdf5 DST [options]``."""
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.data.import_robomimic",
        description="Import a robomimic HDF5 dataset into a dipole_trl demonstration dataset.",
    )
    parser.add_argument("src", help="the robomimic .hdf5 file")
    parser.add_argument("dst", help="the dataset directory to create (or resume)")
    parser.add_argument(
        "--cameras", default="", help="comma-separated cameras; the first is the policy's image"
    )
    parser.add_argument(
        "--proprio", default=",".join(DEFAULT_PROPRIO), help="comma-separated obs keys"
    )
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--depth", dest="depth", action="store_true", default=None, help="require depth"
    )
    group.add_argument("--no-depth", dest="depth", action="store_false", help="import RGB-only")
    parser.add_argument("--image-size", type=int, default=None, help="side of the stored images")
    parser.add_argument("--num-points", type=int, default=4096)
    parser.add_argument(
        "--workspace", type=parse_workspace, default=None, help="x0,y0,z0,x1,y1,z1 (metres)"
    )
    parser.add_argument("--no-flip", action="store_true", help="images are stored upright already")
    parser.add_argument("--convention", default="opencv", choices=["opencv", "opengl"])
    parser.add_argument("--depth-scale", type=float, default=1.0, help="metres per depth unit")
    parser.add_argument("--hole-filling", default="none", choices=list(HoleFilling.__args__))
    parser.add_argument("--filter", default=None, help="import only the demos of mask/<filter>")
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--no-progress", action="store_true")
    add_suite_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        n = import_robomimic(
            args.src,
            args.dst,
            cameras=[c for c in args.cameras.split(",") if c] or None,
            proprio=[p for p in args.proprio.split(",") if p],
            depth=args.depth,
            image_size=args.image_size,
            num_points=args.num_points,
            workspace=args.workspace,
            flip=not args.no_flip,
            convention=args.convention,
            depth_scale=args.depth_scale,
            hole_filling=args.hole_filling,
            filter_key=args.filter,
            task=args.task,
            level=args.level,
            seed=args.seed,
            progress=not args.no_progress,
        )
    except (DatasetImportError, FileNotFoundError) as err:
        parser.exit(2, f"error: {err}\n")
    logger.info("%s: %d episodes", args.dst, n)
    return 0
