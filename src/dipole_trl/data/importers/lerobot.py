"""Imports LeRobot datasets (layouts v2.1 and v3.0) into a demonstration dataset.

Read with ``pyarrow`` and PyAV (``av``); the ``lerobot`` package itself is not needed
(it wants another Python, torch and numpy than this project). The two layouts::

    v2.1                                              v3.0
    meta/info.json   features, fps, path templates    meta/info.json
    meta/episodes.jsonl  {"episode_index", "length"}  meta/episodes/chunk-000/file-000.parquet
                                                         episode_index, length, data/chunk_index,
                                                         data/file_index, videos/<key>/chunk_index,
                                                         videos/<key>/file_index,
                                                         videos/<key>/from_timestamp, .../to_timestamp
    data/chunk-000/episode_000000.parquet  (one       data/chunk-000/file-000.parquet (many
        episode a file)                                   episodes a file, column episode_index)
    videos/chunk-000/<key>/episode_000000.mp4         videos/<key>/chunk-000/file-000.mp4 (many
                                                          episodes a file, from_timestamp on)

Rows of an episode are ordered by ``frame_index``; the video frame of a row is the one
at ``from_timestamp + timestamp`` (within half a frame period). Features are mapped to
roles by ``mapping`` (the command's ``--map feature=role,...``)::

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
    check_finite,
    make_episode,
    parse_workspace,
    read_camera_info,
    source_path,
    suite_metadata,
)
from dipole_trl.data.writer import DemonstrationWriter
from dipole_trl.transforms.real_camera import CameraPipeline, HoleFilling, decode_image

__all__ = ["ROLES", "VERSIONS", "default_mapping", "import_lerobot", "main"]

logger = logging.getLogger(__name__)

ROLES = ("rgb", "depth", "proprio", "action")
VERSIONS = ("v2.1", "v3.0")


def _deps():
    try:
        import av
        import pyarrow.parquet as pq
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "importing LeRobot datasets needs pyarrow and av: pip install -e '.[data]'"
        ) from err
    return pq, av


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


class _Layout:
    """``meta/`` of a LeRobot dataset: version, features, episodes and where their files are."""

    def __init__(self, root: Path) -> None:
        self.root = root
        info_path = root / "meta" / "info.json"
        if not info_path.is_file():
            held = sorted(p.name for p in root.iterdir()) if root.is_dir() else []
            raise DatasetImportError(
                f"{root}: not a LeRobot dataset: meta/info.json is missing (the directory holds "
                f"{held})"
            )
        try:
            self.info = json.loads(info_path.read_text())
        except ValueError as err:
            raise DatasetImportError(f"{info_path}: not JSON ({err})") from None
        self.version = str(self.info.get("codebase_version"))
        if self.version not in VERSIONS:
            raise DatasetImportError(
                f"{info_path}: codebase_version {self.version!r}, expected one of {VERSIONS}"
            )
        for key in ("features", "fps", "data_path"):
            if key not in self.info:
                raise DatasetImportError(
                    f"{info_path}: missing key {key!r}; it holds {sorted(self.info)}"
                )
        self.features: dict[str, Any] = self.info["features"]
        self.fps = float(self.info["fps"])
        self.episodes = self._episodes()

    def _episodes(self) -> list[dict[str, Any]]:
        pq, _ = _deps()
        meta = self.root / "meta"
        if self.version == "v2.1":
            path = meta / "episodes.jsonl"
            if not path.is_file():
                raise DatasetImportError(
                    f"{self.root}: meta/episodes.jsonl is missing (v2.1 layout)"
                )
            rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        else:
            files = sorted((meta / "episodes").glob("chunk-*/file-*.parquet"))
            if not files:
                raise DatasetImportError(
                    f"{self.root}: meta/episodes/chunk-*/file-*.parquet is missing (v3.0 layout)"
                )
            rows = []
            for f in files:
                rows += pq.read_table(f).to_pylist()
        for r in rows:
            if "episode_index" not in r or "length" not in r:
                raise DatasetImportError(
                    f"{self.root}: an episode record lacks episode_index / length: {sorted(r)}"
                )
        return sorted(rows, key=lambda r: int(r["episode_index"]))

    def data_file(self, ep: Mapping) -> Path:
        if self.version == "v2.1":
            index = int(ep["episode_index"])
            chunk = index // int(self.info.get("chunks_size", 1000))
            rel = self.info["data_path"].format(episode_chunk=chunk, episode_index=index)
        else:
            rel = self.info["data_path"].format(
                chunk_index=int(ep["data/chunk_index"]), file_index=int(ep["data/file_index"])
            )
        return self.root / rel

    def video_file(self, ep: Mapping, key: str) -> tuple[Path, float]:
        """The mp4 of ``key`` holding episode ``ep`` and the episode's start time in it."""
        if "video_path" not in self.info:
            raise DatasetImportError(f"{self.root}: meta/info.json has no video_path for {key!r}")
        if self.version == "v2.1":
            index = int(ep["episode_index"])
            chunk = index // int(self.info.get("chunks_size", 1000))
            rel = self.info["video_path"].format(
                episode_chunk=chunk, video_key=key, episode_index=index
            )
            return self.root / rel, 0.0
        cols = [
            f"videos/{key}/chunk_index",
            f"videos/{key}/file_index",
            f"videos/{key}/from_timestamp",
        ]
        missing = [c for c in cols if c not in ep]
        if missing:
            raise DatasetImportError(
                f"{self.root}: meta/episodes: episode {ep['episode_index']} has no {missing}"
            )
        rel = self.info["video_path"].format(
            video_key=key, chunk_index=int(ep[cols[0]]), file_index=int(ep[cols[1]])
        )
        return self.root / rel, float(ep[cols[2]])


def _decode(
    av, path: Path, times: np.ndarray, fps: float, *, depth: bool, where: str
) -> np.ndarray:
    """The frames of ``path`` at ``times`` (s): uint8 ``[L, H, W, 3]`` or uint16 ``[L, H, W]``."""
    if not path.is_file():
        raise DatasetImportError(f"{where}: video {path} is missing")
    tol = 0.5 / fps
    out: list[np.ndarray | None] = [None] * len(times)
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        start = float(times.min()) - tol
        if start > 0 and stream.time_base is not None:
            container.seek(int(start / stream.time_base), stream=stream, backward=True)
        stop = float(times.max()) + tol
        for frame in container.decode(stream):
            t = float(frame.time)
            if t > stop:
                break
            hit = np.nonzero(np.abs(times - t) < tol)[0]
            if hit.size:
                if depth:
                    fmt = "gray16le" if "16" in frame.format.name else "gray"
                    array = frame.to_ndarray(format=fmt)
                else:
                    array = frame.to_ndarray(format="rgb24")
                for i in hit:
                    out[i] = array
    missing = [i for i, x in enumerate(out) if x is None]
    if missing:
        raise DatasetImportError(
            f"{where}: video {path} has no frame at {times[missing[0]]:.4f} s (row "
            f"{missing[0]}; {len(missing)} of {len(times)} rows without a frame): the video is "
            "shorter than the episode"
        )
    return np.stack(out)


def _column(table, name: str, where: str) -> np.ndarray:
    if name not in table.column_names:
        raise DatasetImportError(
            f"{where}: missing column {name!r}; the file holds {table.column_names}"
        )
    col = table.column(name)
    values = col.to_pylist()
    if values and isinstance(values[0], dict) and "bytes" in values[0]:  # an image feature
        return np.stack([decode_image(v["bytes"], f"{where}: {name!r}") for v in values])
    try:
        return np.asarray(values, dtype=np.float64)
    except (ValueError, TypeError):
        raise DatasetImportError(f"{where}: column {name!r} is not numeric ({col.type})") from None


def _read_episode(
    layout: _Layout, ep: Mapping, mapping: Mapping[str, str], depth_scale: float
) -> dict:
    """Every array of one episode, checked; raises naming the file, episode and key."""
    pq, av = _deps()
    index = int(ep["episode_index"])
    path = layout.data_file(ep)
    where = f"{path}: episode {index}"
    if not path.is_file():
        raise DatasetImportError(f"{layout.root}: episode {index}: data file {path} is missing")
    table = pq.read_table(path)
    if "episode_index" in table.column_names and layout.version == "v3.0":
        keep = np.asarray(table.column("episode_index").to_pylist()) == index
        table = table.filter(keep)
    length = table.num_rows
    if length != int(ep["length"]):
        raise DatasetImportError(
            f"{where}: {length} rows, meta/episodes says length {int(ep['length'])}; expected the same"
        )
    if length == 0:
        raise DatasetImportError(f"{where}: no rows")
    order = np.arange(length)
    if "frame_index" in table.column_names:
        frames = np.asarray(table.column("frame_index").to_pylist())
        order = np.argsort(frames, kind="stable")
        if not np.array_equal(frames[order], np.arange(length)):
            raise DatasetImportError(
                f"{where}: frame_index is {frames[order][:8].tolist()}..., expected 0..{length - 1}"
            )
    if "timestamp" in table.column_names:
        times = np.asarray(table.column("timestamp").to_pylist(), dtype=np.float64)[order]
    else:
        times = np.arange(length) / layout.fps
    out: dict[str, Any] = {"length": length, "proprio": [], "depth": []}
    for feature, role in mapping.items():
        spec = layout.features[feature]
        if spec.get("dtype") == "video":
            video, t0 = layout.video_file(ep, feature)
            array = _decode(av, video, t0 + times, layout.fps, depth=role == "depth", where=where)
        else:
            array = _column(table, feature, where)[order]
        if role == "depth":
            array = array.astype(np.float32)
            if spec.get("dtype") == "video":
                array *= np.float32(depth_scale)
            if array.ndim == 4 and array.shape[-1] == 1:
                array = array[..., 0]
            out["depth"].append((feature, array))
        elif role == "rgb":
            if array.ndim != 4 or array.shape[-1] != 3:
                raise DatasetImportError(
                    f"{where}: {feature!r}: got frames {list(array.shape)}, expected [L, H, W, 3]"
                )
            out["rgb"] = np.ascontiguousarray(array, dtype=np.uint8)
        else:
            values = array.reshape(length, -1)
            check_finite(values, f"{where}: {feature!r}")
            if role == "action":
                out["action"] = values
            else:
                out["proprio"].append(values)
    rgb_hw = out["rgb"].shape[1:3]
    for n, (feature, d) in enumerate(out["depth"]):
        if d.ndim != 3:
            raise DatasetImportError(
                f"{where}: depth {feature!r}: got {list(d.shape)}, expected [L, H, W]"
            )
        if n == 0 and d.shape[1:] != rgb_hw:
            raise DatasetImportError(
                f"{where}: depth {feature!r} is {d.shape[1]}x{d.shape[2]}, its image "
                f"{[k for k, r in mapping.items() if r == 'rgb'][0]!r} is {rgb_hw[0]}x{rgb_hw[1]}; "
                "expected the depth registered to the image (same size)"
            )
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
    layout = _Layout(root)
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
    first = _read_episode(layout, chosen[0], mapping, depth_scale)
    for ep in chosen[1:]:
        _read_episode(layout, ep, mapping, depth_scale)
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
            arrays = first if e == 0 else _read_episode(layout, chosen[e], mapping, depth_scale)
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
