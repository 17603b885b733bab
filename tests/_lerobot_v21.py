"""A LeRobot v2.1 dataset with RGB-D video, written by pyarrow and PyAV (never by dipole_trl).

The public v2.1 layout: ``meta/info.json`` (features, fps, path templates),
``meta/episodes.jsonl``, one parquet per episode under ``data/chunk-000/`` and one mp4
per episode and video key under ``videos/chunk-000/<key>/``; colour in H.264, depth in
lossless 16-bit FFV1 (millimetres), as LeRobot's depth videos store it. LeRobot keeps no
calibration: ``cameras.json`` beside it holds the depth camera's intrinsics and
camera-to-world extrinsics (OpenCV axes), as a user would write them. The scene is the
importer tests' floor (z = 0) seen from 1 m; the actions follow the proprioception, so a
policy can learn them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from _import_utils import camera, floor_depth

FPS = 10
RGB = "observation.images.front"
DEPTH = "observation.images.front_depth"


def _video(path: Path, frames: np.ndarray, *, depth: bool) -> None:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as c:
        s = c.add_stream("ffv1" if depth else "libx264", rate=FPS)
        s.width, s.height = frames.shape[2], frames.shape[1]
        s.pix_fmt = "gray16le" if depth else "yuv420p"
        if not depth:
            s.options = {"crf": "18"}
        for f in frames:
            vf = av.VideoFrame.from_ndarray(f, format="gray16le" if depth else "rgb24")
            for p in s.encode(vf):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def episode_arrays(episode: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """``(state [L, 3], action [L, 4])``: the action is a fixed function of the state."""
    t = np.arange(length, dtype=np.float32) / max(length - 1, 1)
    phase = 0.3 * episode
    state = np.stack([np.sin(2 * t + phase), np.cos(2 * t + phase), t], -1).astype(np.float32)
    action = np.concatenate([0.5 * state, state[:, :1] - state[:, 1:2]], -1).astype(np.float32)
    return state, action


def write_lerobot_v21(root: str | Path, *, lengths=(14, 12, 16, 13), size: int = 32) -> Path:
    """Writes the dataset at ``root`` (and ``root/cameras.json``); returns ``root``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    (root / "meta").mkdir(parents=True)
    features = {
        RGB: {"dtype": "video", "shape": [size, size, 3], "names": ["height", "width", "channels"]},
        DEPTH: {
            "dtype": "video", "shape": [size, size, 1], "names": ["height", "width", "channels"],
            "info": {"video.is_depth_map": True, "video.codec": "ffv1", "video.pix_fmt": "gray16le"},
        },
        "observation.state": {"dtype": "float32", "shape": [3], "names": None},
        "action": {"dtype": "float32", "shape": [4], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    }  # fmt: skip
    info = {
        "codebase_version": "v2.1", "robot_type": "test", "fps": FPS, "chunks_size": 1000,
        "total_episodes": len(lengths), "total_frames": int(sum(lengths)),
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        "features": features,
    }  # fmt: skip
    (root / "meta" / "info.json").write_text(json.dumps(info))
    k, e = camera(size)
    depth_mm = np.round(floor_depth(k, e, size) * 1000).astype(np.uint16)
    yy, xx = np.mgrid[0:size, 0:size]
    lines = []
    for ep, length in enumerate(lengths):
        state, action = episode_arrays(ep, length)
        table = pa.table(
            {
                "observation.state": state.tolist(),
                "action": action.tolist(),
                "timestamp": (np.arange(length) / FPS).tolist(),
                "frame_index": list(range(length)),
                "episode_index": [ep] * length,
            }
        )
        (root / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(table, root / "data" / "chunk-000" / f"episode_{ep:06d}.parquet")
        base = (40 + 10 * np.arange(length) + 5 * ep) % 200
        colour = np.stack(
            [np.stack([xx * 2 + b, yy * 2 + b, np.full_like(xx, b)], -1) for b in base]
        ).astype(np.uint8)
        _video(root / "videos" / "chunk-000" / RGB / f"episode_{ep:06d}.mp4", colour, depth=False)
        _video(
            root / "videos" / "chunk-000" / DEPTH / f"episode_{ep:06d}.mp4",
            np.repeat(depth_mm[None], length, 0),
            depth=True,
        )
        lines.append(json.dumps({"episode_index": ep, "tasks": ["reach"], "length": length}))
    (root / "meta" / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    (root / "cameras.json").write_text(
        json.dumps({DEPTH: {"intrinsics": k.tolist(), "extrinsics": e.tolist()}})
    )
    return root
