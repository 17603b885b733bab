"""Imports LeRobot datasets (layouts v2.1 and v3.0) into a demonstration dataset.

The dataset's files (``meta/``, ``data/``, ``videos/``, both layouts) are read by
:mod:`~dipole_trl.data.importers.lerobot_layout`; this module maps its features to the
policy's keys and writes them. Features are mapped to roles by ``mapping`` (the
command's ``--map feature=role,...``)::

    rgb        a video or image feature: the policy's image
    depth      a video (16-bit grey, ``depth_scale`` metres a unit) or float feature
               [H, W] (metres); several are fused into one cloud, the first is
               registered to the rgb camera (same size)
    proprio    float features, concatenated in the order given
    action     the action feature

The default mapping reads ``meta/info.json``: ``action``, ``observation.state``, the
first image / video feature that is not a depth map (``info["video.is_depth_map"]`` or
``depth`` in its name) as rgb, every depth map as depth. LeRobot stores no camera
calibration: depth needs ``camera_info`` (a JSON file or dict ``{depth feature:
{"intrinsics": 3x3, "extrinsics": 4x4 camera-to-world, "distortion": [k1, k2, p1, p2,
k3]?}}``). Every episode is checked before the first step is written; an interrupted
import resumes.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from dipole_trl.data.importers.episode import (
    DatasetImportError,
    add_suite_arguments,
    make_episode,
    parse_workspace,
    read_camera_info,
    source_path,
    suite_metadata,
)
from dipole_trl.data.importers.lerobot_layout import VERSIONS, LeRobotLayout, read_episode
from dipole_trl.data.writer import DemonstrationWriter
from dipole_trl.transforms.real_camera import CameraPipeline, HoleFilling

__all__ = ["ROLES", "VERSIONS", "default_mapping", "import_lerobot", "main"]

logger = logging.getLogger(__name__)

ROLES = ("rgb", "depth", "proprio", "action")


def _is_visual(spec: Mapping) -> bool:
    return spec.get("dtype") in ("video", "image")


def _is_depth(name: str, spec: Mapping) -> bool:
    info = spec.get("info") or {}
    return bool(info.get("video.is_depth_map")) or "depth" in name.split(".")[-1]


def default_mapping(features: Mapping[str, Mapping]) -> dict[str, str]:
    """The mapping used when none is given (module docstring), from ``info["features"]``.

    Examples:
        >>> default_mapping({"observation.images.top": {"dtype": "video"},
        ...                  "observation.state": {"dtype": "float32"},
        ...                  "action": {"dtype": "float32"}})
        {'observation.images.top': 'rgb', 'observation.state': 'proprio', 'action': 'action'}
    """
    out: dict[str, str] = {}
    visual = sorted(k for k, v in features.items() if _is_visual(v))
    colour = [k for k in visual if not _is_depth(k, features[k])]
    if colour:
        out[colour[0]] = "rgb"
    for k in visual:
        if _is_depth(k, features[k]):
            out[k] = "depth"
    if "observation.state" in features:
        out["observation.state"] = "proprio"
    if "action" in features:
        out["action"] = "action"
    return out


def parse_mapping(text: str) -> dict[str, str]:
    """``"a=rgb,b=proprio"`` -> ``{"a": "rgb", "b": "proprio"}`` (order kept)."""
    out: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        if "=" not in item:
            raise ValueError(f"--map: got {item!r}, expected FEATURE=ROLE with ROLE in {ROLES}")
        feature, role = item.rsplit("=", 1)
        out[feature] = role
    return out


def import_lerobot(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    *,
    mapping: Mapping[str, str] | None = None,
    camera_info: str | os.PathLike | Mapping | None = None,
    image_size: int | None = None,
    num_points: int = 4096,
    workspace=None,
    convention: str = "opencv",
    depth_scale: float = 0.001,
    hole_filling: HoleFilling = "none",
    episodes: Sequence[int] | None = None,
    task: str | None = None,
    level: str = "L0",
    seed: int = 42,
    progress: bool = True,
) -> int:
    """Imports a LeRobot dataset directory (v2.1 or v3.0) into the dataset directory ``dst``.

    Args:
        src: the LeRobot dataset root (``meta/``, ``data/``, ``videos/``).
        dst: the dataset directory (created, or resumed after an interruption).

    Keyword Args:
        mapping: ``{feature: role}`` (module docstring); default :func:`default_mapping`.
        camera_info: JSON file or dict of each depth feature's ``intrinsics``,
            camera-to-world ``extrinsics`` and optional ``distortion``.
        image_size: side of the stored square images (centre square, ``INTER_AREA``;
            default: the video's smaller side).
        num_points: points per fused cloud.
        workspace: world-frame crop box ``(low_xyz, high_xyz)`` of the points.
        convention: camera axes of the extrinsics, ``"opencv"`` or ``"opengl"``.
        depth_scale: metres per unit of a depth video (0.001: 16-bit millimetres).
        hole_filling: :func:`~dipole_trl.transforms.fill_depth_holes` method for real depth.
        episodes: LeRobot episode indices to import (default: all).
        task, level: the simulator task the data was recorded in, if any
            (:func:`~dipole_trl.data.importers.episode.suite_metadata`): training then
            evaluates there.
        seed: seeds the point sampler (episode ``e`` of ``dst`` uses ``seed + e``).
        progress: a tqdm bar.

    Returns:
        The number of episodes in ``dst``.

    Raises:
        DatasetImportError: not a LeRobot directory or an unknown version, a mapped
            feature missing, rows / frames / lengths that disagree, NaN actions or
            states, depth of another size than its image, a depth camera without
            intrinsics; named by file, episode and key. Nothing is written then.

    Examples:
        >>> # import_lerobot("lerobot/pusht", "datasets/pusht")
        >>> # python -m dipole_trl.data.import_lerobot lerobot/pusht datasets/pusht \\
        >>> #     --map observation.image=rgb,observation.state=proprio,action=action
    """
    root = Path(src)
    layout = LeRobotLayout(root)
    mapping = dict(mapping) if mapping else default_mapping(layout.features)
    for feature, role in mapping.items():
        if role not in ROLES:
            raise DatasetImportError(f"mapping: {feature!r}={role!r}: role must be one of {ROLES}")
        if feature not in layout.features:
            raise DatasetImportError(
                f"{root}/meta/info.json: missing feature {feature!r} (mapped to {role}); the "
                f"dataset has {sorted(layout.features)}"
            )
    for role in ("rgb", "action"):
        if list(mapping.values()).count(role) != 1:
            raise DatasetImportError(
                f"mapping {mapping}: expected exactly one feature mapped to {role!r}; the "
                f"dataset has {sorted(layout.features)}"
            )
    if "proprio" not in mapping.values():
        raise DatasetImportError(f"mapping {mapping}: no feature mapped to 'proprio'")
    depth_features = [k for k, r in mapping.items() if r == "depth"]
    cams: dict[str, Any] = {}
    if isinstance(camera_info, (str, os.PathLike)):
        cams = json.loads(Path(camera_info).read_text())
    elif camera_info is not None:
        cams = dict(camera_info)
    intrinsics = extrinsics = None
    if depth_features:
        pairs = [read_camera_info(cams, k, f"{root}: camera_info") for k in depth_features]
        intrinsics = np.stack([p[0] for p in pairs])
        extrinsics = np.stack([p[1] for p in pairs])
    distortion = [cams[k].get("distortion") for k in depth_features]
    if not any(d is not None for d in distortion):
        distortion = None
    elif any(d is None for d in distortion):
        distortion = [d if d is not None else [0.0, 0.0, 0.0, 0.0] for d in distortion]

    chosen = layout.episodes
    if episodes is not None:
        known = {int(e["episode_index"]) for e in chosen}
        unknown = sorted(set(episodes) - known)
        if unknown:
            raise DatasetImportError(
                f"{root}: episodes {unknown} do not exist; it has {sorted(known)}"
            )
        chosen = [e for e in chosen if int(e["episode_index"]) in set(episodes)]
    if not chosen:
        raise DatasetImportError(f"{root}: no episode to import")
    # every episode checked (and decoded) before the first write; the arrays are kept only
    # for the first one, the others are read again when written (bounded memory)
    first = read_episode(layout, chosen[0], mapping, depth_scale)
    for ep in chosen[1:]:
        read_episode(layout, ep, mapping, depth_scale)
    h, w = first["rgb"].shape[1:3]
    size = int(image_size or min(h, w))
    info = {
        "source": source_path(root),
        "source_format": f"LeRobot {layout.version}",
        "fps": layout.fps,
        "mapping": mapping,
        "image_size": size,
        "num_points": num_points if depth_features else None,
        "convention": convention,
        "hole_filling": hole_filling,
        "distortion": distortion,
        "workspace": None if workspace is None else [list(map(float, b)) for b in workspace],
        "point_cloud": (
            f"fused from the depth of {depth_features}"
            if depth_features
            else f"none: no depth feature mapped in {root} (RGB-only import)"
        ),
        **suite_metadata(
            task,
            level,
            action_dim=first["action"].shape[1],
            proprio_dim=sum(p.shape[1] for p in first["proprio"]),
            where=str(root),
        ),
    }
    pipeline = CameraPipeline(
        size,
        num_points,
        workspace=workspace,
        distortion=distortion,
        hole_filling=hole_filling,
        convention=convention,  # type: ignore[arg-type]
    )
    capacity = sum(int(e["length"]) for e in chosen)
    with DemonstrationWriter(dst, metadata=info, capacity=capacity) as writer:
        start = writer.num_episodes
        if start:
            logger.info("%s: resuming the import at episode %d of %d", dst, start, len(chosen))
        for e in tqdm(
            range(start, len(chosen)),
            desc=f"import {root.name}",
            unit="episode",
            disable=not progress,
            initial=start,
            total=len(chosen),
        ):
            arrays = first if e == 0 else read_episode(layout, chosen[e], mapping, depth_scale)
            depth = np.stack([d for _, d in arrays["depth"]], 1) if arrays["depth"] else None
            episode = make_episode(
                actions=arrays["action"],
                proprio=np.concatenate(arrays["proprio"], axis=1),
                rgb=arrays["rgb"],
                pipeline=pipeline,
                depth=depth,
                intrinsics=intrinsics,
                extrinsics=extrinsics,
                seed=seed + e,
            )
            writer.add_episode(episode, info={"source_episode": int(chosen[e]["episode_index"])})
        return writer.num_episodes


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m dipole_trl.data.import_lerobot SRC_DIR DST [options]``."""
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.data.import_lerobot",
        description="Import a LeRobot dataset (v2.1 or v3.0) into a dipole_trl demonstration dataset.",
    )
    parser.add_argument(
        "src", help="the LeRobot dataset directory (meta/info.json, data/, videos/)"
    )
    parser.add_argument("dst", help="the dataset directory to create (or resume)")
    parser.add_argument(
        "--map",
        default="",
        help="FEATURE=ROLE,... with ROLE in rgb, depth, proprio, action (default: from meta/info.json)",
    )
    parser.add_argument(
        "--camera-info",
        default=None,
        help="JSON: {depth feature: {intrinsics, extrinsics, distortion}}",
    )
    parser.add_argument("--image-size", type=int, default=None)
    parser.add_argument("--num-points", type=int, default=4096)
    parser.add_argument(
        "--workspace", type=parse_workspace, default=None, help="x0,y0,z0,x1,y1,z1 (metres)"
    )
    parser.add_argument("--convention", default="opencv", choices=["opencv", "opengl"])
    parser.add_argument(
        "--depth-scale", type=float, default=0.001, help="metres per depth-video unit"
    )
    parser.add_argument("--hole-filling", default="none", choices=list(HoleFilling.__args__))
    parser.add_argument(
        "--episodes", default="", help="comma-separated episode indices (default: all)"
    )
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--no-progress", action="store_true")
    add_suite_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        n = import_lerobot(
            args.src,
            args.dst,
            mapping=parse_mapping(args.map) or None,
            camera_info=args.camera_info,
            image_size=args.image_size,
            num_points=args.num_points,
            workspace=args.workspace,
            convention=args.convention,
            depth_scale=args.depth_scale,
            hole_filling=args.hole_filling,
            episodes=[int(e) for e in args.episodes.split(",") if e] or None,
            task=args.task,
            level=args.level,
            seed=args.seed,
            progress=not args.no_progress,
        )
    except (DatasetImportError, FileNotFoundError, ValueError) as err:
        parser.exit(2, f"error: {err}\n")
    logger.info("%s: %d episodes", args.dst, n)
    return 0
