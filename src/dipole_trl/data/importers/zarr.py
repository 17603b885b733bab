"""Imports Diffusion Policy / DP3 zarr replay buffers into a demonstration dataset.

Their layout (``diffusion_policy.common.replay_buffer.ReplayBuffer``)::

    store.zarr/
    ├── data/
    │   ├── img          uint8    [S, H, W, 3]   (channels last)
    │   ├── depth        float32  [S, H, W]
    │   ├── point_cloud  float32  [S, Np, 3 or 6]  xyz (+ rgb, DP3)
    │   ├── state        float32  [S, Ds]
    │   └── action       float32  [S, Da]
    └── meta/episode_ends  int64  [E]          cumulative, episode e = rows ends[e-1]..ends[e]

Mapped to keys.py: ``img -> RGB_KEY`` (to ``[3, H, W]``), ``depth -> DEPTH_KEY``,
``point_cloud -> POINT_CLOUD_KEY`` (+ ``POINT_COLOR_KEY`` in 0..1 when it has 6
channels), ``state -> PROPRIO_KEY``, ``action -> ACTION_KEY``. Everything is checked
before a single step is written, so a bad store leaves no dataset behind; an interrupted
import resumes where it stopped (the writer's resume).
"""

from __future__ import annotations

import argparse
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey
from tqdm.auto import tqdm

from dipole_trl.data.importers.episode import (
    DatasetImportError,
    add_suite_arguments,
    suite_metadata,
)
from dipole_trl.data.writer import DemonstrationWriter
from dipole_trl.keys import (
    ACTION_KEY,
    DEPTH_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)

__all__ = ["import_zarr", "ZarrImportError", "DEFAULT_ARRAYS", "main"]

logger = logging.getLogger(__name__)

DEFAULT_ARRAYS: dict[str, NestedKey] = {
    "img": RGB_KEY,
    "depth": DEPTH_KEY,
    "point_cloud": POINT_CLOUD_KEY,
    "state": PROPRIO_KEY,
    "action": ACTION_KEY,
}
"""zarr array under ``data/`` -> key of the dataset."""

_OBSERVATIONS = ("img", "depth", "point_cloud")


class ZarrImportError(ValueError):
    """The store cannot be imported; the message names the array and the episode."""


def _open(src: str | os.PathLike):
    try:
        import zarr
    except ImportError as err:  # pragma: no cover - zarr is a dependency
        raise ImportError("importing zarr stores needs the zarr package: pip install zarr") from err
    if not Path(src).exists():
        raise FileNotFoundError(f"{src}: no such zarr store")
    return zarr.open_group(str(src), mode="r")


def _episode_of(row: int, ends: np.ndarray) -> int:
    return int(np.searchsorted(ends, row, side="right"))


def _check_store(
    root, arrays: Mapping[str, NestedKey], require: Sequence[str]
) -> tuple[np.ndarray, list[str]]:
    if "meta" not in root or "episode_ends" not in root["meta"]:
        raise ZarrImportError(
            "array meta/episode_ends is missing: the store has no episode boundaries"
        )
    ends = np.asarray(root["meta"]["episode_ends"][:]).astype(np.int64)
    if ends.ndim != 1 or ends.size == 0:
        raise ZarrImportError(
            f"array meta/episode_ends: got shape {list(ends.shape)}, expected [E] with E >= 1"
        )
    steps = np.diff(np.concatenate([[0], ends]))
    if (steps <= 0).any():
        e = int(np.nonzero(steps <= 0)[0][0])
        raise ZarrImportError(
            f"array meta/episode_ends: episode {e} has length {int(steps[e])} (ends {ends[max(0, e - 1) : e + 1].tolist()}); "
            "ends must be strictly increasing"
        )
    data = root["data"] if "data" in root else {}
    present = [name for name in arrays if name in data]
    for name in require:
        if name not in data:
            raise ZarrImportError(
                f"array data/{name} is missing (required); the store holds {sorted(data)}"
            )
    if not any(name in present for name in _OBSERVATIONS):
        raise ZarrImportError(
            f"no observation array: expected one of data/{', data/'.join(_OBSERVATIONS)}; the store holds {sorted(data)}"
        )
    total = int(ends[-1])
    for name in present:
        n = data[name].shape[0]
        if n < total:
            e = _episode_of(n, ends)
            start = 0 if e == 0 else int(ends[e - 1])
            raise ZarrImportError(
                f"array data/{name} has {n} rows, meta/episode_ends needs {total}: episode {e} "
                f"(rows {start}..{int(ends[e])}) is incomplete"
            )
        if n > total:
            raise ZarrImportError(
                f"array data/{name} has {n} rows, meta/episode_ends ends at {total}: "
                f"{n - total} rows after the last episode ({len(ends) - 1})"
            )
    for name in ("action", "state"):
        if name in present:
            values = np.asarray(data[name][:])
            bad = ~np.isfinite(values.reshape(values.shape[0], -1)).all(-1)
            if bad.any():
                row = int(np.nonzero(bad)[0][0])
                e = _episode_of(row, ends)
                start = 0 if e == 0 else int(ends[e - 1])
                raise ZarrImportError(
                    f"array data/{name} is not finite (NaN or inf) in episode {e} at step {row - start} (row {row})"
                )
    if "img" in present and (data["img"].ndim != 4 or data["img"].shape[-1] != 3):
        raise ZarrImportError(
            f"array data/img: got shape {list(data['img'].shape)}, expected [S, H, W, 3]"
        )
    if "point_cloud" in present and (
        data["point_cloud"].ndim != 3 or data["point_cloud"].shape[-1] not in (3, 6)
    ):
        raise ZarrImportError(
            f"array data/point_cloud: got shape {list(data['point_cloud'].shape)}, expected [S, Np, 3] or [S, Np, 6]"
        )
    return ends, present


def _convert(name: str, key: NestedKey, chunk: np.ndarray, out: dict) -> None:
    if name == "img":
        img = torch.from_numpy(np.ascontiguousarray(chunk)).permute(0, 3, 1, 2)
        if img.dtype != torch.uint8:
            img = img.float()
            img = (img * 255 if img.max() <= 1.0 else img).round().clamp(0, 255).to(torch.uint8)
        out[key] = img.contiguous()
    elif name == "point_cloud":
        pc = torch.from_numpy(np.ascontiguousarray(chunk)).float()
        out[key] = pc[..., :3].contiguous()
        if pc.shape[-1] == 6:
            color = pc[..., 3:]
            out[POINT_COLOR_KEY] = (color / 255.0 if color.max() > 1.0 else color).contiguous()
    else:
        t = torch.from_numpy(np.ascontiguousarray(chunk))
        out[key] = t.float() if t.dtype == torch.float64 else t


def import_zarr(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    *,
    arrays: Mapping[str, NestedKey] = DEFAULT_ARRAYS,
    require: Sequence[str] = ("action", "state"),
    metadata: Mapping | None = None,
    task: str | None = None,
    level: str = "L0",
    progress: bool = True,
) -> int:
    """Imports a Diffusion Policy / DP3 zarr store into the dataset directory ``dst``.

    Args:
        src: the ``.zarr`` directory.
        dst: the dataset directory (created, or resumed if an earlier import of the
            same ``src`` was interrupted).

    Keyword Args:
        arrays: which ``data/`` arrays go to which key (default :data:`DEFAULT_ARRAYS`;
            arrays absent from the store are skipped unless required).
        require: arrays that must exist (at least one of img / depth / point_cloud
            always must).
        metadata: extra ``info`` for the dataset's metadata.
        task, level: the simulator task the data was recorded in, if any
            (:func:`~dipole_trl.data.importers.episode.suite_metadata`): training then
            evaluates there.
        progress: show a tqdm progress bar over episodes.

    Returns:
        The number of episodes in ``dst``.

    Raises:
        ZarrImportError: a required array is missing, lengths disagree with
            ``meta/episode_ends``, or actions / states are not finite; the message
            names the array and the episode.

    Examples:
        >>> # import_zarr("data/pusht/pusht_cchi_v7_replay.zarr", "datasets/pusht")
        >>> # python -m dipole_trl.data.import_zarr data/pusht/pusht_cchi_v7_replay.zarr datasets/pusht
    """
    root = _open(src)
    ends, present = _check_store(root, arrays, require)
    data = root["data"]
    info = {
        "source": str(Path(src).resolve()),
        "source_format": "zarr (Diffusion Policy / DP3 ReplayBuffer)",
    }
    info.update(metadata or {})
    info.update(
        suite_metadata(
            task,
            level,
            action_dim=_width(data, "action"),
            proprio_dim=_width(data, "state"),
            where=str(src),
        )
    )
    with DemonstrationWriter(dst, metadata=info, capacity=int(ends[-1])) as writer:
        first = writer.num_episodes
        if first:
            logger.info("%s: resuming the import at episode %d of %d", dst, first, len(ends))
        for e in tqdm(
            range(first, len(ends)),
            desc=f"import {Path(src).name}",
            unit="episode",
            disable=not progress,
            initial=first,
            total=len(ends),
        ):
            start = 0 if e == 0 else int(ends[e - 1])
            stop = int(ends[e])
            entries: dict = {}
            for name in present:
                _convert(name, arrays[name], data[name][start:stop], entries)
            writer.add_episode(TensorDict(entries, [stop - start]), info={"source_episode": e})
        return writer.num_episodes


def _width(data, name: str) -> int:
    return int(np.prod(data[name].shape[1:])) if name in data else 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m dipole_trl.data.import_zarr SRC DST [--require img,state,action] [--no-progress]``."""
    parser = argparse.ArgumentParser(
        prog="python -m dipole_trl.data.import_zarr",
        description="Import a Diffusion Policy / DP3 zarr store into a dipole_trl demonstration dataset.",
    )
    parser.add_argument("src", help="the .zarr store (data/..., meta/episode_ends)")
    parser.add_argument("dst", help="the dataset directory to create (or resume)")
    parser.add_argument(
        "--require", default="action,state", help="comma-separated data/ arrays that must exist"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_suite_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        n = import_zarr(
            args.src,
            args.dst,
            require=[r for r in args.require.split(",") if r],
            task=args.task,
            level=args.level,
            progress=not args.no_progress,
        )
    except (ZarrImportError, DatasetImportError, FileNotFoundError) as err:
        parser.exit(2, f"error: {err}\n")
    logger.info("%s: %d episodes", args.dst, n)
    return 0
