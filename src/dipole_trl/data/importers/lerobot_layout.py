"""Reading a LeRobot dataset's files (layouts v2.1 and v3.0): its episodes, checked, as arrays.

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
at ``from_timestamp + timestamp`` (within half a frame period). What each feature becomes
(its role) is the importer's (``lerobot.py``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dipole_trl.data.importers.episode import DatasetImportError, check_finite
from dipole_trl.transforms.frame_ops import decode_image

__all__ = ["VERSIONS", "LeRobotLayout", "read_episode"]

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


class LeRobotLayout:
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


def read_episode(
    layout: LeRobotLayout, ep: Mapping, mapping: Mapping[str, str], depth_scale: float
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
