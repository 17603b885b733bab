"""The dataset directory's metadata file: schema, atomic writes, key names.

A demonstration dataset is a directory::

    root/
    ├── metadata.json          the commit record (this module); written atomically
    ├── storage/               TorchRL LazyMemmapStorage (one memmap file per key)
    │   ├── storage_metadata.json, meta.json, action.memmap, observation/rgb.memmap, ...
    └── .writer.lock           held (flock) by the one writer that may append

``metadata.json`` (schema version 1)::

    {
      "format": "dipole_trl.demonstrations", "schema_version": 1,
      "created": "...", "updated": "...",
      "capacity": 100000,                      steps the memmap files can hold
      "storage": "storage",                    sub-directory of the memmap storage
      "keys": {"observation.rgb": {"key": ["observation", "rgb"],
                                    "shape": [3, 96, 96], "dtype": "uint8"}, ...},
                                               per-step shape (no time dim); with the
                                               trajectory markers "episode", "next.done",
                                               "step_count" (TorchRL's SliceSampler reads them)
      "num_episodes": 10, "num_steps": 1234,
      "episode_lengths": [...], "episode_ends": [...],   cumulative, as Diffusion Policy's zarr
      "episodes": [{"length": 120, "camera": {"intrinsics": 3x3, "extrinsics": 4x4},
                    "info": {...}}, ...],       camera of the first frame, the caller's info
      "normalizer": {"action": {"min": [...], "max": [...]}, ...},  per channel, all episodes
      "info": {...},                           the writer's ``metadata=`` argument
      "provenance": {"dipole_trl": "0.1.0", "torch": ..., "torchrl": ..., "command": [...]}
    }

Only the steps of the episodes listed here exist: rows of the memmap files past
``num_steps`` are leftovers of an interrupted write and are overwritten by the next one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from tensordict.utils import NestedKey

from dipole_trl.atomic import write_json_atomic

__all__ = [
    "SCHEMA_VERSION",
    "FORMAT",
    "check_benchmark_version",
    "read_metadata",
    "write_json_atomic",
    "key_name",
    "name_key",
]

SCHEMA_VERSION = 1
FORMAT = "dipole_trl.demonstrations"
METADATA_FILE = "metadata.json"
STORAGE_DIR = "storage"
LOCK_FILE = ".writer.lock"
_REQUIRED = (
    "capacity",
    "keys",
    "num_episodes",
    "num_steps",
    "episode_lengths",
    "episode_ends",
    "normalizer",
)


def key_name(key: NestedKey) -> str:
    """``("observation", "rgb")`` -> ``"observation.rgb"`` (the metadata's spelling)."""
    return key if isinstance(key, str) else ".".join(key)


def name_key(name: str) -> NestedKey:
    """Inverse of :func:`key_name`."""
    parts = tuple(name.split("."))
    return parts[0] if len(parts) == 1 else parts


def check_benchmark_version(root: str | os.PathLike, meta: dict[str, Any]) -> None:
    """Refuses a dataset of a benchmark task recorded under another benchmark version.

    The version (``info["benchmark_version"]``, written by the generator) changes when
    what an episode is changes (placement rule, scenes, stored keys): demonstrations of
    another version must never be mixed into a run. Datasets of tasks that are not this
    library's (imported ones) or that record no version pass.

    Raises:
        ValueError: the recorded version is not the task's version now (names the file,
            both versions and how to regenerate).
    """
    info = meta.get("info") or {}
    task, recorded = info.get("task"), info.get("benchmark_version")
    if task is None or recorded is None:
        return
    from dipole_trl.envs.make import benchmark_version_of

    expected = benchmark_version_of(str(task), info.get("level"))
    if expected is not None and recorded != expected:
        raise ValueError(
            f"{Path(root) / METADATA_FILE}: benchmark_version {recorded!r} for task {task!r}, "
            f"expected {expected} (this dipole_trl's {task} envs); regenerate the "
            "demonstrations (python -m dipole_trl.data.generate) or pass "
            "check_version=False to read them anyway"
        )


def read_metadata(root: str | os.PathLike) -> dict[str, Any]:
    """Reads and checks ``root/metadata.json``.

    Raises:
        FileNotFoundError: ``root`` holds no dataset.
        ValueError: the file is not valid JSON, not a dipole_trl dataset, lacks a field,
            or is of a newer schema (names the file).
    """
    path = Path(root) / METADATA_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no demonstration dataset here (metadata.json missing)")
    try:
        meta = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(
            f"{path}: not valid JSON ({err}); the dataset's commit record is damaged"
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ValueError(f"{path}: format {found!r}, expected {FORMAT!r}")
    missing = [k for k in _REQUIRED if k not in meta]
    if missing:
        raise ValueError(f"{path}: fields {missing} missing, expected every one of {list(_REQUIRED)}")
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if int(meta.get("schema_version", -1)) > SCHEMA_VERSION:
        raise ValueError(
            f"{path}: schema_version {meta.get('schema_version')}, this dipole_trl reads "
            f"<= {SCHEMA_VERSION}; upgrade dipole_trl"
        )
    return meta
