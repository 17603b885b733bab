"""Appends whole demonstration episodes to a dataset directory, atomically.

Protocol of :meth:`DemonstrationWriter.add_episode` (``metadata.py`` draws the layout):

1. the episode is checked against the dataset's key schema (set by the first episode)
   and given TorchRL's trajectory markers (``"episode"``, ``("next", "done")``,
   ``"step_count"``), so that a stock ``SliceSampler`` reads the storage as is;
2. its steps are written to the memmap files at rows ``num_steps .. num_steps + L``;
3. TorchRL's ``storage_metadata.json`` gets the new length, replaced atomically (tensordict's
   ``meta.json`` files are written once, with the first episode, and never rewritten);
4. ``metadata.json`` gains the episode and is replaced atomically: the commit point.

Every file of a commit is thus written atomically; the memmap rows are written in place,
past the committed steps.

A process killed before step 4 leaves ``metadata.json`` as it was: the partial rows are
invisible and the next writer overwrites them, so a restarted generator that skips
``writer.num_episodes`` episodes neither duplicates nor drops one. (Durability against
power loss would also need an ``msync`` of the memmap files; a process crash does not.)

Kept whole: the lock, the schema check, the row writes and the commit are the four steps of
one atomic append and share the writer's in-memory ``metadata.json``; the layout and the
storage checks are already their own modules (``metadata.py``, ``storage.py``).
"""

from __future__ import annotations

import datetime as _dt
import fcntl
import logging
import os
import shutil
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
import torchrl
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import LazyMemmapStorage

import dipole_trl
from dipole_trl.atomic import remove_stale_temporaries
from dipole_trl.data.metadata import (
    FORMAT,
    LOCK_FILE,
    METADATA_FILE,
    SCHEMA_VERSION,
    STORAGE_DIR,
    key_name,
    read_metadata,
    write_json_atomic,
)
from dipole_trl.data.storage import check_storage, map_storage, write_storage_length
from dipole_trl.keys import (
    ACTION_KEY,
    DEPTH_KEY,
    EPISODE_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    NEXT_DONE_KEY,
    POINT_CLOUD_KEY,
    PROPRIO_KEY,
    RGB_KEY,
    STEP_COUNT_KEY,
)

__all__ = ["DemonstrationWriter", "DEFAULT_CAPACITY", "DEFAULT_STATS_KEYS", "open_storage"]

logger = logging.getLogger(__name__)

DEFAULT_CAPACITY = 100_000
"""Steps a new dataset can hold. The memmap files are sparse: unused rows cost no disk."""

DEFAULT_STATS_KEYS: tuple[NestedKey, ...] = (ACTION_KEY, PROPRIO_KEY, POINT_CLOUD_KEY)
"""Keys whose per-channel min / max the writer keeps (last dim = channels)."""


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def open_storage(root: Path, meta: Mapping[str, Any]) -> LazyMemmapStorage:
    """Maps the memmap files of a dataset in place (shared, no copy) with the committed length.

    The files are checked against ``metadata.json`` first (:func:`~dipole_trl.data.storage.check_storage`)
    and mapped from it, not from TorchRL's files: a short file is refused, never grown.
    """
    path = root / meta.get("storage", STORAGE_DIR)
    storage = LazyMemmapStorage(int(meta["capacity"]), scratch_dir=path, existsok=True)
    if meta["num_steps"] > 0:
        check_storage(root, meta)
        storage._storage = map_storage(root, meta, writable=True)
        storage.initialized = True
        # metadata.json, not TorchRL's storage_metadata.json, is the commit record: a
        # write interrupted after step 3 may have left a larger length there.
        storage._len = int(meta["num_steps"])
    return storage


def _leaves(td: TensorDictBase) -> dict[NestedKey, torch.Tensor]:
    return {k: td.get(k) for k in td.keys(include_nested=True, leaves_only=True)}


def _with_markers(
    leaves: dict[NestedKey, torch.Tensor], index: int, length: int
) -> dict[NestedKey, torch.Tensor]:
    """TorchRL's trajectory markers of episode ``index``: what a stock ``SliceSampler`` reads.

    ``"episode"`` int64 ``[L]`` (the dataset's index; a caller's value is replaced),
    ``("next", "done")`` bool ``[L, 1]`` (True on the last step) and ``"step_count"``
    int64 ``[L, 1]`` (``0 .. L-1``, unless the episode brings its own, as DART data does).
    """
    done = torch.zeros(length, 1, dtype=torch.bool)
    done[-1] = True
    out = {**leaves, EPISODE_KEY: torch.full((length,), index, dtype=torch.int64)}
    out[NEXT_DONE_KEY] = done
    out.setdefault(STEP_COUNT_KEY, torch.arange(length, dtype=torch.int64).unsqueeze(-1))
    return out


class DemonstrationWriter:
    """Creates a demonstration dataset directory, or resumes appending to one.

    Args:
        root: the dataset directory (created if missing).

    Keyword Args:
        metadata: JSON-serializable description stored under ``"info"`` (task, env
            settings, generator seed, ...). When resuming, new entries are added and a
            value that contradicts the stored one raises ``ValueError``.
        capacity: steps the dataset can hold (fixed when it is created; memmap files
            are sparse). Ignored when resuming.
        stats_keys: keys whose per-channel min / max are kept for the normalizer.

    Only one writer may hold a dataset at a time (an ``flock`` on ``root/.writer.lock``,
    released by the OS if the process dies).

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from dipole_trl.keys import ACTION_KEY, PROPRIO_KEY
        >>> root = tempfile.mkdtemp()
        >>> with DemonstrationWriter(root, metadata={"task": "demo"}) as w:
        ...     w.add_episode(TensorDict({ACTION_KEY: torch.zeros(5, 2),
        ...                               PROPRIO_KEY: torch.ones(5, 3)}, [5]))
        0
        >>> DemonstrationWriter(root).num_episodes     # a restarted writer resumes
        1
    """

    def __init__(
        self,
        root: str | os.PathLike,
        *,
        metadata: Mapping[str, Any] | None = None,
        capacity: int = DEFAULT_CAPACITY,
        stats_keys: Sequence[NestedKey] = DEFAULT_STATS_KEYS,
    ) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.root / LOCK_FILE, "a")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise RuntimeError(
                f"{self.root}: another DemonstrationWriter is appending to it"
            ) from None
        # under the lock, the directory is ours: temporaries of a killed writer go
        remove_stale_temporaries(self.root)
        remove_stale_temporaries(self.root / STORAGE_DIR)
        self._stats_keys = [k for k in stats_keys]
        if (self.root / METADATA_FILE).is_file():
            self._meta = read_metadata(self.root)
            if self._merge_info(dict(metadata or {})):
                write_json_atomic(self.root / METADATA_FILE, self._meta)
            logger.info("resuming %s at episode %d", self.root, self._meta["num_episodes"])
        else:
            self._meta = self._new_metadata(dict(metadata or {}), int(capacity))
        if self._meta["num_episodes"] == 0:
            # Nothing committed: leftovers of a first write that died are discarded.
            shutil.rmtree(self.root / STORAGE_DIR, ignore_errors=True)
            self._meta["keys"] = {}
        self._storage = open_storage(self.root, self._meta)
        self._closed = False

    # ------------------------------------------------------------------ metadata
    def _new_metadata(self, info: dict, capacity: int) -> dict[str, Any]:
        if capacity <= 0:
            raise ValueError(f"capacity: got {capacity}, expected a positive number of steps")
        meta = {
            "format": FORMAT,
            "schema_version": SCHEMA_VERSION,
            "created": _now(),
            "updated": _now(),
            "capacity": capacity,
            "storage": STORAGE_DIR,
            "keys": {},
            "num_episodes": 0,
            "num_steps": 0,
            "episode_lengths": [],
            "episode_ends": [],
            "episodes": [],
            "normalizer": {},
            "info": info,
            "provenance": {
                "dipole_trl": dipole_trl.__version__,
                "torch": torch.__version__,
                "torchrl": torchrl.__version__,
                "python": sys.version.split()[0],
                "command": list(sys.argv),
            },
        }
        write_json_atomic(self.root / METADATA_FILE, meta)
        return meta

    def _merge_info(self, info: dict) -> bool:
        stored = self._meta.setdefault("info", {})
        clash = {k: (stored[k], v) for k, v in info.items() if k in stored and stored[k] != v}
        if clash:
            detail = "; ".join(f"{k!r}: stored {a!r}, given {b!r}" for k, (a, b) in clash.items())
            raise ValueError(
                f"{self.root}: metadata contradicts the dataset being resumed ({detail})"
            )
        new = any(k not in stored for k in info)
        stored.update(info)
        return new

    @property
    def num_episodes(self) -> int:
        """Episodes committed so far (a resuming generator starts at this index)."""
        return int(self._meta["num_episodes"])

    @property
    def num_steps(self) -> int:
        """Steps committed so far."""
        return int(self._meta["num_steps"])

    @property
    def metadata(self) -> dict[str, Any]:
        """The current ``metadata.json`` content (a copy)."""
        return dict(self._meta)

    # ------------------------------------------------------------------ checking
    def _check(self, episode: TensorDictBase, index: int) -> dict[NestedKey, torch.Tensor]:
        where = f"episode {index}"
        if not isinstance(episode, TensorDictBase):
            raise TypeError(
                f"{where}: got {type(episode).__name__}, expected a TensorDict with batch_size [L]"
            )
        if episode.batch_dims != 1 or episode.batch_size[0] == 0:
            raise ValueError(
                f"{where}: got batch_size {list(episode.batch_size)}, expected [L] with L >= 1"
            )
        if "next" in episode.keys():
            # a rollout's "next" repeats the observations one step later: not stored
            episode = episode.exclude("next")
        leaves = _leaves(episode)
        length = episode.batch_size[0]
        schema = self._meta["keys"]
        # datasets written before the markers existed keep their schema
        if not schema or key_name(NEXT_DONE_KEY) in schema:
            leaves = _with_markers(leaves, index, length)
        if ACTION_KEY not in leaves:
            raise KeyError(
                f"{where}: missing key {ACTION_KEY!r}; the episode holds {sorted(map(str, leaves))}"
            )
        for key, value in leaves.items():
            if not isinstance(value, torch.Tensor):
                raise TypeError(
                    f"{where}: key {key!r} holds {type(value).__name__}, expected a tensor"
                )
        if RGB_KEY in leaves and (
            leaves[RGB_KEY].dtype != torch.uint8
            or leaves[RGB_KEY].ndim != 4
            or leaves[RGB_KEY].shape[1] != 3
        ):
            v = leaves[RGB_KEY]
            raise ValueError(
                f"{where}: key {RGB_KEY!r}: got {v.dtype} {list(v.shape)}, expected uint8 [{length}, 3, H, W]"
            )
        for key, value in leaves.items():
            # depth may be NaN where a camera has no reading (the point cloud drops it)
            if key == DEPTH_KEY or not (value.is_floating_point() or value.is_complex()):
                continue
            bad = ~torch.isfinite(value).reshape(length, -1).all(-1)
            if bad.any():
                step = int(bad.nonzero()[0])
                raise ValueError(
                    f"{where}: key {key!r} is not finite at step {step} of {length} "
                    f"({int(bad.sum())} steps hold NaN or inf); expected finite values"
                )
        if schema:
            names = {key_name(k) for k in leaves}
            if names != set(schema):
                raise KeyError(
                    f"{where}: keys {sorted(names)} differ from the dataset's {sorted(schema)} "
                    f"(missing {sorted(set(schema) - names)}, extra {sorted(names - set(schema))})"
                )
            for key, value in leaves.items():
                spec = schema[key_name(key)]
                if (
                    list(value.shape[1:]) != spec["shape"]
                    or str(value.dtype).removeprefix("torch.") != spec["dtype"]
                ):
                    raise ValueError(
                        f"{where}: key {key!r}: got {str(value.dtype).removeprefix('torch.')} "
                        f"{list(value.shape)}, expected {spec['dtype']} [{length}, "
                        f"{', '.join(map(str, spec['shape']))}]"
                    )
        return leaves

    # ------------------------------------------------------------------ writing
    def add_episode(self, episode: TensorDictBase, *, info: Mapping[str, Any] | None = None) -> int:
        """Appends one whole episode atomically and returns its index.

        Args:
            episode: ``TensorDict`` with ``batch_size=[L]`` holding the per-step entries
                (``RGB_KEY`` uint8 ``[L, 3, H, W]``, ``DEPTH_KEY`` ``[L, H, W]``,
                ``INTRINSICS_KEY`` ``[L, 3, 3]``, ``EXTRINSICS_KEY`` ``[L, 4, 4]``,
                ``POINT_CLOUD_KEY`` ``[L, N, 3]``, ``POINT_COLOR_KEY`` ``[L, N, 3]``,
                ``PROPRIO_KEY`` ``[L, Dp]``,
                ``ACTION_KEY`` ``[L, Da]``; only the action is required, extra entries
                are kept, a ``"next"`` sub-tensordict is dropped). Every episode of a
                dataset must hold the same keys, per-step shapes and dtypes.

        Keyword Args:
            info: JSON-serializable per-episode record (seed, success, ...).

        Raises:
            KeyError / ValueError / TypeError: the episode does not fit the schema, or its
                floating-point entries hold NaN or inf (depth excepted: NaN there is a
                missing reading); the message names the key, episode and step.
            RuntimeError: the dataset's capacity would be exceeded.
        """
        if self._closed:
            raise RuntimeError(f"{self.root}: the writer is closed")
        index = self.num_episodes
        leaves = self._check(episode, index)
        length = next(iter(leaves.values())).shape[0]
        start = self.num_steps
        capacity = int(self._meta["capacity"])
        if start + length > capacity:
            raise RuntimeError(
                f"{self.root}: episode {index} of {length} steps does not fit: {start} of "
                f"{capacity} steps used; create the dataset with a larger capacity="
            )
        data = TensorDict(leaves, [length]).to("cpu")
        self._write_rows(start, data)
        # TorchRL's length record, atomically (its own dumps rewrites tensordict's
        # meta.json in place: a kill there left the storage unreadable)
        write_storage_length(self.root / self._meta["storage"], start + length)
        self._commit(index, length, leaves, dict(info or {}))
        return index

    def _write_rows(self, start: int, data: TensorDictBase) -> None:
        self._storage.set(torch.arange(start, start + data.shape[0]), data)

    def _commit(self, index: int, length: int, leaves: dict, info: dict) -> None:
        meta = dict(self._meta)
        if not meta["keys"]:
            meta["keys"] = {
                key_name(k): {
                    "key": [k] if isinstance(k, str) else list(k),
                    "shape": list(v.shape[1:]),
                    "dtype": str(v.dtype).removeprefix("torch."),
                }
                for k, v in leaves.items()
            }
        record: dict[str, Any] = {"length": length}
        if INTRINSICS_KEY in leaves and EXTRINSICS_KEY in leaves:
            record["camera"] = {
                "intrinsics": leaves[INTRINSICS_KEY][0].tolist(),
                "extrinsics": leaves[EXTRINSICS_KEY][0].tolist(),
            }
        if info:
            record["info"] = info
        stats = {name: dict(v) for name, v in meta["normalizer"].items()}
        for key in self._stats_keys:
            if key not in leaves:
                continue
            value = leaves[key].float()
            value = value.reshape(-1, value.shape[-1]) if value.ndim > 1 else value.reshape(-1, 1)
            lo, hi = value.amin(0), value.amax(0)
            name = key_name(key)
            if name in stats:
                lo = torch.minimum(lo, torch.tensor(stats[name]["min"]))
                hi = torch.maximum(hi, torch.tensor(stats[name]["max"]))
            stats[name] = {"min": lo.tolist(), "max": hi.tolist()}
        meta.update(
            num_episodes=index + 1,
            num_steps=meta["num_steps"] + length,
            episode_lengths=[*meta["episode_lengths"], length],
            episode_ends=[*meta["episode_ends"], meta["num_steps"] + length],
            episodes=[*meta["episodes"], record],
            normalizer=stats,
            updated=_now(),
        )
        write_json_atomic(self.root / METADATA_FILE, meta)
        self._meta = meta

    def close(self) -> None:
        """Releases the dataset (further ``add_episode`` calls raise)."""
        if not self._closed:
            self._closed = True
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()

    def __enter__(self) -> DemonstrationWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(root={str(self.root)!r}, num_episodes={self.num_episodes}, num_steps={self.num_steps})"
