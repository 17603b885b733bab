"""The dataset's memmap files: checked against ``metadata.json``, mapped without TorchRL's files.

``metadata.json`` (``metadata.py``) is the commit record; it also fixes every key's
per-step shape, dtype and the ``capacity``, hence the exact byte size of each memmap file
``storage/<key path>.memmap`` (``[capacity, *shape]``). This module

* checks a dataset before anything reads it (:func:`check_storage`): every file present
  at its exact size, the episode ends consistent with the stored steps, the normalizer
  statistics finite (they are the per-channel min / max over every value of their keys,
  so a single NaN or inf anywhere in them shows there);
* maps the files (:func:`map_storage`) straight from that record, read-only for readers
  (a copy-on-write mapping: nothing a reader does reaches the files) and without reading
  TorchRL's ``storage_metadata.json`` / tensordict's ``meta.json``, which a killed writer of
  an older version may have left empty;
* writes TorchRL's ``storage_metadata.json`` atomically (:func:`write_storage_length`), so
  the directory still opens with a plain ``LazyMemmapStorage.loads``.

A file that is too short is never grown (mapping it shared would extend it with zeros that
a run would then train on): it is refused, naming the file, the expected and the found size.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import MemoryMappedTensor, TensorDict

from dipole_trl.atomic import write_json_atomic
from dipole_trl.data.metadata import METADATA_FILE, STORAGE_DIR

__all__ = [
    "DatasetError",
    "check_storage",
    "map_storage",
    "storage_files",
    "write_storage_length",
]

#: TorchRL's record of a storage's length, beside the memmap files.
TORCHRL_STORAGE_FILE = "storage_metadata.json"


class DatasetError(ValueError):
    """A dataset directory whose files disagree with its ``metadata.json``."""


def _dtype(name: str, where: str) -> torch.dtype:
    dtype = getattr(torch, name, None)
    if not isinstance(dtype, torch.dtype):
        raise DatasetError(f"{where}: dtype {name!r} is not a torch dtype")
    return dtype


def storage_files(root: str | os.PathLike, meta: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Every key's memmap file with the shape, dtype and byte size ``metadata.json`` implies.

    Returns:
        ``{key name: {"key": tuple, "path": Path, "shape": [capacity, *shape],
        "dtype": torch.dtype, "bytes": int}}``.
    """
    root = Path(root)
    storage = root / meta.get("storage", STORAGE_DIR)
    capacity = int(meta["capacity"])
    out = {}
    for name, spec in meta["keys"].items():
        parts = list(spec["key"])
        dtype = _dtype(spec["dtype"], f"{root / METADATA_FILE}: keys.{name}")
        shape = [capacity, *map(int, spec["shape"])]
        out[name] = {
            "key": parts[0] if len(parts) == 1 else tuple(parts),
            "path": storage.joinpath(*parts[:-1], f"{parts[-1]}.memmap"),
            "shape": shape,
            "dtype": dtype,
            "bytes": math.prod(shape) * dtype.itemsize,
        }
    return out


def _check_episode_ends(path: Path, meta: Mapping[str, Any]) -> None:
    num_episodes, num_steps = int(meta["num_episodes"]), int(meta["num_steps"])
    capacity = int(meta["capacity"])
    ends, lengths = list(meta["episode_ends"]), list(meta["episode_lengths"])
    if not 0 <= num_steps <= capacity:
        raise DatasetError(
            f"{path}: num_steps {num_steps}, expected 0 <= num_steps <= capacity {capacity}"
        )
    if len(ends) != num_episodes or len(lengths) != num_episodes:
        raise DatasetError(
            f"{path}: {len(ends)} episode_ends and {len(lengths)} episode_lengths, expected "
            f"num_episodes = {num_episodes} of each"
        )
    previous = 0
    for i, (end, length) in enumerate(zip(ends, lengths)):
        if int(end) - previous != int(length) or int(length) < 1:
            raise DatasetError(
                f"{path}: episode {i}: episode_ends[{i}] = {end} after {previous} makes "
                f"{int(end) - previous} steps, episode_lengths[{i}] says {length} (expected "
                "equal and >= 1)"
            )
        previous = int(end)
    if previous != num_steps:
        raise DatasetError(
            f"{path}: episode_ends end at step {previous}, num_steps is {num_steps}; the "
            "episodes must cover exactly the stored steps"
        )


def _check_normalizer(path: Path, meta: Mapping[str, Any]) -> None:
    for name, stats in meta.get("normalizer", {}).items():
        for which in ("min", "max"):
            value = torch.tensor(stats[which], dtype=torch.float64)
            bad = (~torch.isfinite(value)).nonzero().flatten()
            if bad.numel():
                raise DatasetError(
                    f"{path}: normalizer.{name}.{which}[{int(bad[0])}] is "
                    f"{value[bad[0]].item()}: key {name!r} holds a non-finite value (NaN or "
                    "inf) in some episode; fix or drop that episode and write the dataset again"
                )


def check_storage(root: str | os.PathLike, meta: Mapping[str, Any]) -> None:
    """Refuses a dataset whose files or records disagree with its ``metadata.json``.

    Checks the episode ends against ``num_steps`` and ``capacity``, every memmap file's
    presence and exact size, and that the normalizer statistics are finite.

    Raises:
        DatasetError: names the file (or the field of ``metadata.json``), what was expected
            and what was found.

    Examples:
        >>> import tempfile, torch, pathlib
        >>> from tensordict import TensorDict
        >>> from dipole_trl.data import DemonstrationWriter, read_metadata
        >>> from dipole_trl.keys import ACTION_KEY
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> with DemonstrationWriter(root, capacity=10) as w:
        ...     _ = w.add_episode(TensorDict({ACTION_KEY: torch.zeros(5, 2)}, [5]))
        >>> os.truncate(root / "storage" / "action.memmap", 8)
        >>> try:
        ...     check_storage(root, read_metadata(root))
        ... except DatasetError as err:
        ...     print(str(err).split(": ", 1)[1])
        80 bytes expected (capacity 10 x [2] float32), found 8
    """
    root = Path(root)
    record = root / METADATA_FILE
    _check_episode_ends(record, meta)
    _check_normalizer(record, meta)
    if int(meta["num_episodes"]) == 0:
        return
    for spec in storage_files(root, meta).values():
        path = spec["path"]
        if not path.is_file():
            raise DatasetError(
                f"{path}: missing; {record} lists key {spec['key']!r} "
                f"({spec['bytes']} bytes expected)"
            )
        found = path.stat().st_size
        if found != spec["bytes"]:
            per_step = spec["shape"][1:]
            raise DatasetError(
                f"{path}: {spec['bytes']} bytes expected (capacity {spec['shape'][0]} x "
                f"{per_step} {str(spec['dtype']).removeprefix('torch.')}), found {found}"
            )


def map_storage(
    root: str | os.PathLike, meta: Mapping[str, Any], *, writable: bool = False
) -> TensorDict:
    """The memmap files of a checked dataset as a ``TensorDict [capacity]`` of ``MemoryMappedTensor``.

    Args:
        root: the dataset directory; ``meta`` its ``metadata.json``.

    Keyword Args:
        writable: map the files shared (the writer); ``False`` maps them copy-on-write,
            so that the dataset on disk cannot change through this mapping.

    Call :func:`check_storage` first: a short file cannot be mapped.
    """
    files = storage_files(root, meta)
    mode = "r+" if writable else "r"
    leaves = {
        spec["key"]: MemoryMappedTensor.from_filename(
            spec["path"], spec["dtype"], spec["shape"], mode=mode
        )
        for spec in files.values()
    }
    return TensorDict(leaves, batch_size=[int(meta["capacity"])])


def write_storage_length(path: str | os.PathLike, length: int) -> None:
    """TorchRL's ``storage_metadata.json`` (the storage's length) in ``path``, atomically."""
    path = Path(path)
    target = path / TORCHRL_STORAGE_FILE
    try:
        stored = json.loads(target.read_text())
    except (OSError, ValueError):
        stored = {"metadata": {}, "is_pytree": False}
    stored["len"] = int(length)
    write_json_atomic(target, stored)
