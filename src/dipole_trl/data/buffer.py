"""Reading demonstrations: a TorchRL replay buffer of Diffusion Policy windows.

:class:`DemonstrationBuffer` maps a dataset directory read-only and samples windows of it
through a :class:`~dipole_trl.data.windows.WindowSampler` and a
:class:`~dipole_trl.data.windows.WindowStorage` (``windows.py`` draws a window's timing
and padding); :func:`load_demonstrations` opens one for a train / validation split of
the episodes (:func:`split_episodes`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter
from torchrl.envs.transforms import Transform

from dipole_trl.data.metadata import (
    STORAGE_DIR,
    check_benchmark_version,
    name_key,
    read_metadata,
)
from dipole_trl.data.prefetch import Prefetcher
from dipole_trl.data.storage import DatasetError, check_storage, map_storage
from dipole_trl.data.windows import WindowSampler, WindowStorage
from dipole_trl.keys import ACTION_KEY, OBS_KEY

__all__ = [
    "WindowSampler",
    "WindowStorage",
    "DemonstrationBuffer",
    "load_demonstrations",
    "split_episodes",
]


def split_episodes(
    num_episodes: int, val_ratio: float, seed: int = 0
) -> tuple[list[int], list[int]]:
    """Splits episode ids into train and validation ids (Diffusion Policy's ``get_val_mask``).

    ``round(num_episodes * val_ratio)`` episodes, at least 1 when ``val_ratio > 0`` and at
    most ``num_episodes - 1``, are drawn for validation with ``seed``.

    Examples:
        >>> split_episodes(10, 0.2, seed=0)
        ([0, 1, 2, 3, 4, 5, 8, 9], [6, 7])
    """
    if not 0.0 <= val_ratio < 1.0:
        raise ValueError(f"val_ratio: got {val_ratio}, expected 0 <= val_ratio < 1")
    ids = list(range(num_episodes))
    if val_ratio == 0.0 or num_episodes < 2:
        return ids, []
    n_val = min(max(1, round(num_episodes * val_ratio)), num_episodes - 1)
    val = sorted(
        np.random.default_rng(seed).choice(num_episodes, size=n_val, replace=False).tolist()
    )
    return [i for i in ids if i not in set(val)], val


class DemonstrationBuffer(TensorDictReplayBuffer):
    """A demonstration dataset directory as a TorchRL replay buffer of windows.

    ``sample()`` returns a ``TensorDict`` ``[B]`` with the observation history of every
    ``obs_keys`` entry ``[B, To, ...]``, the action chunk ``ACTION_KEY`` ``[B, T, Da]``,
    the pad mask ``ACTION_PAD_KEY`` bool ``[B, T]`` and TorchRL's ``"index"`` ``[B, T]``
    (module docstring: timing and padding). Indexing (``buffer[i]``) returns steps. The
    memmap files are mapped, not copied, so every process opens the same bytes.

    Args:
        root: a dataset written by :class:`~dipole_trl.data.DemonstrationWriter` or
            :func:`~dipole_trl.data.import_zarr`.

    Keyword Args:
        horizon, n_obs_steps, n_action_steps: window geometry (``T``, ``To``, ``Ta``).
        episodes: ids of the episodes to sample (default all; see
            :func:`load_demonstrations` for a train / validation split).
        batch_size: default batch size of ``sample()`` (needed with ``prefetch``).
        prefetch: number of batches prepared ahead, in one background thread, in the order
            ``sample()`` would draw them; :meth:`state_dict` is where the batches returned
            so far leave the stream, so a checkpoint resumes exactly.
        device: where ``sample()`` delivers batches (default: where they are read, the
            CPU). On CUDA, prefetched batches are pinned in the thread and copied with
            ``non_blocking=True``; on the CPU nothing is pinned.
        obs_keys: the keys read as history (default every key under ``"observation"``).
        chunk_keys: the keys read over the whole window (default ``[ACTION_KEY]``).
        with_replacement, seed: as in :class:`WindowSampler`.
        transform: applied to each sample (e.g. :class:`~dipole_trl.transforms.RandomCrop`).
        check_version: refuse a dataset of a benchmark task whose recorded
            ``benchmark_version`` is not the task's version now
            (:func:`~dipole_trl.data.metadata.check_benchmark_version`); ``False`` reads
            it anyway (to inspect old data).

    The dataset is checked before it is mapped
    (:func:`~dipole_trl.data.storage.check_storage`) and mapped read-only: nothing this
    buffer does writes to it.

    Raises:
        ValueError: the dataset holds no episode, or is of another benchmark version.
        DatasetError (a ``ValueError``): a memmap file is missing or not of the size
            ``metadata.json`` implies, the episode ends disagree with the stored steps, or
            the normalizer statistics are not finite (a NaN or inf in the data); the
            message names the file or field, what was expected and what was found.
        KeyError: an ``obs_keys`` / ``chunk_keys`` entry is not stored (names it and the
            stored keys).

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from dipole_trl.data import DemonstrationWriter
        >>> from dipole_trl.keys import ACTION_KEY, ACTION_PAD_KEY, PROPRIO_KEY
        >>> root = tempfile.mkdtemp()
        >>> with DemonstrationWriter(root) as w:
        ...     for L in (6, 9):
        ...         _ = w.add_episode(TensorDict({ACTION_KEY: torch.randn(L, 2),
        ...                                       PROPRIO_KEY: torch.randn(L, 3)}, [L]))
        >>> rb = DemonstrationBuffer(root, horizon=4, n_obs_steps=2, batch_size=8, seed=0)
        >>> s = rb.sample()
        >>> s[PROPRIO_KEY].shape, s[ACTION_KEY].shape, s[ACTION_PAD_KEY].shape
        (torch.Size([8, 2, 3]), torch.Size([8, 4, 2]), torch.Size([8, 4]))
        >>> list(rb.normalizer_stats())
        ['action', ('observation', 'proprio')]
    """

    def __init__(
        self,
        root: str | os.PathLike,
        *,
        horizon: int,
        n_obs_steps: int = 1,
        n_action_steps: int | None = None,
        episodes: Sequence[int] | None = None,
        batch_size: int | None = None,
        prefetch: int | None = None,
        device: str | torch.device | None = None,
        obs_keys: Sequence[NestedKey] | None = None,
        chunk_keys: Sequence[NestedKey] = (ACTION_KEY,),
        with_replacement: bool = False,
        seed: int | None = None,
        transform: Transform | Callable | None = None,
        check_version: bool = True,
    ) -> None:
        root = Path(root)
        meta = read_metadata(root)
        if check_version:
            check_benchmark_version(root, meta)
        if meta["num_episodes"] == 0:
            raise ValueError(f"{root}: the dataset holds no episode yet")
        stored = [name_key(n) for n in meta["keys"]]
        if obs_keys is None:
            obs_keys = [k for k in stored if isinstance(k, tuple) and k[0] == OBS_KEY]
        for k in [*obs_keys, *chunk_keys]:
            if k not in stored:
                raise KeyError(f"{root}: key {k!r} is not in the dataset; it holds {stored}")
        path = root / meta.get("storage", STORAGE_DIR)
        storage = WindowStorage(
            int(meta["capacity"]),
            scratch_dir=path,
            existsok=True,
            n_obs_steps=n_obs_steps,
            obs_keys=obs_keys,
            chunk_keys=chunk_keys,
        )
        # Checked, then mapped copy-on-write from metadata.json (the commit record, see
        # DemonstrationWriter): zero-copy, and nothing read here can grow or change a
        # file; steps past num_steps are an interrupted write.
        check_storage(root, meta)
        storage._storage = map_storage(root, meta, writable=False)
        storage.initialized = True
        storage._len = int(meta["num_steps"])
        sampler = WindowSampler(
            meta["episode_ends"],
            horizon=horizon,
            n_obs_steps=n_obs_steps,
            n_action_steps=n_action_steps,
            episodes=episodes,
            with_replacement=with_replacement,
            seed=seed,
        )
        # Our own prefetch, not TorchRL's (prefetch.py says why).
        if prefetch and batch_size is None:
            raise ValueError("prefetch: needs a batch_size, the size of the batches prepared")
        super().__init__(
            storage=storage,
            sampler=sampler,
            writer=ImmutableDatasetWriter(),
            batch_size=batch_size,
            transform=transform,
        )
        self.root = root
        self.metadata = meta
        self._target = None if device is None else torch.device(device)
        self._ahead = int(prefetch or 0)
        #: pinned host memory for asynchronous copies: only for prefetched CUDA batches
        self.pin_prefetched = (
            self._ahead > 0 and self._target is not None and (self._target.type == "cuda")
        )
        self._prefetcher: Prefetcher | None = None
        self._stream_state: dict[str, Any] | None = None  # after the last batch returned

    # ------------------------------------------------------------------ sampling stream
    def sample(self, batch_size: int | None = None, return_info: bool = False, **kwargs):
        """The next batch of windows, on ``device`` (prefetched when ``prefetch`` is set)."""
        if not self._ahead:
            out = super().sample(batch_size, return_info=return_info, **kwargs)
            if self._target is None:
                return out
            return (out[0].to(self._target), out[1]) if return_info else out.to(self._target)
        if return_info or kwargs or batch_size not in (None, self._batch_size):
            raise ValueError(
                f"a prefetching buffer samples batches of {self._batch_size} only, without "
                f"info or options; got batch_size={batch_size}, return_info={return_info}, "
                f"{sorted(kwargs)}"
            )
        if self._prefetcher is None:
            self._stream_state = self.sampler.state_dict()
            self._prefetcher = Prefetcher(self._draw, self._ahead)
        try:
            batch, self._stream_state = self._prefetcher.get()
        except BaseException:
            if self._prefetcher.stopped:  # the thread's error: the stream ended with it
                self._prefetcher = None
            raise
        if self._target is None or batch.device == self._target:
            return batch
        return batch.to(self._target, non_blocking=self.pin_prefetched)

    def _draw(self) -> tuple[TensorDictBase, dict[str, Any]]:
        """One prefetched batch and the sampler's state after it (in the prefetch thread)."""
        batch = TensorDictReplayBuffer.sample(self)
        # a snapshot: the sampler replaces its permutation, it never edits it
        state = self.sampler.state_dict()
        if self.pin_prefetched:
            batch = batch.pin_memory()
        return batch, state

    def _stop_prefetch(self) -> None:
        if self._prefetcher is not None:
            self._prefetcher.stop()
            self._prefetcher = None

    def shutdown(self, timeout: float | None = None) -> None:
        self._stop_prefetch()
        super().shutdown(timeout)

    def state_dict(self) -> dict[str, Any]:
        """Where the sampling stream stands after the batches returned so far.

        The buffer's only mutable state (its storage is a dataset on disk): the
        :class:`WindowSampler`'s state, as of the last batch ``sample()`` returned, not
        as of the last one prefetched. A checkpoint stores it and resumes exactly.
        """
        if self._prefetcher is not None:
            return self._stream_state
        return self.sampler.state_dict()

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Continues the stream from :meth:`state_dict` (prefetched batches are dropped)."""
        self._stop_prefetch()
        self.sampler.load_state_dict(state_dict)

    @classmethod
    def for_policy(cls, root: str | os.PathLike, config: Any, **kwargs: Any) -> DemonstrationBuffer:
        """The buffer a policy trains on: its window and only the observations it reads.

        ``config`` is a :class:`~dipole_trl.configs.policy.PolicyConfig`; ``n_obs_steps``,
        ``horizon`` and ``n_action_steps`` come from ``config.window`` (so the buffer
        and the policy cannot disagree), and ``obs_keys`` are ``config.observation_keys``
        (no depth map is read for a policy that never looks at one).
        """
        for name in ("horizon", "n_obs_steps", "n_action_steps", "obs_keys"):
            if name in kwargs:
                raise TypeError(f"for_policy: {name!r} comes from the config; do not pass it")
        to, horizon, ta = config.window
        return cls(
            root,
            horizon=horizon,
            n_obs_steps=to,
            n_action_steps=ta,
            obs_keys=list(config.observation_keys),
            **kwargs,
        )

    @property
    def num_episodes(self) -> int:
        """Episodes in the dataset (all of them, whatever the split)."""
        return int(self.metadata["num_episodes"])

    @property
    def episodes(self) -> list[int]:
        """Ids of the episodes this buffer samples."""
        return list(self.sampler.episodes)

    @property
    def episode_ends(self) -> list[int]:
        return list(self.metadata["episode_ends"])

    def episode(self, index: int) -> TensorDictBase:
        """All steps of one episode, ``[L]`` (read from the memmap files)."""
        ends = self.metadata["episode_ends"]
        if not 0 <= index < len(ends):
            raise IndexError(f"episode {index} out of range, the dataset has {len(ends)} episodes")
        start = 0 if index == 0 else ends[index - 1]
        return self.storage.get(torch.arange(start, ends[index]))

    def normalizer_stats(
        self, *, episodes: Sequence[int] | None = None, recompute: bool = False
    ) -> dict[NestedKey, dict[str, torch.Tensor]]:
        """Per-channel ``{key: {"min": Tensor, "max": Tensor}}`` for ``policy.set_normalization``.

        Computed over the episodes trained on: ``episodes`` (default this buffer's). Only
        when those are every episode of the dataset are the dataset-wide values of
        ``metadata.json`` read instead of the data (a 100-episode run on a 200-episode
        dataset gets the ranges of its 100).

        Keyword Args:
            episodes: the episode ids (e.g. every DDP rank's shards together).
            recompute: read the data even when every episode is selected.
        """
        episodes = self.episodes if episodes is None else sorted(int(e) for e in episodes)
        if not recompute and sorted(episodes) == list(range(self.num_episodes)):
            return {
                name_key(name): {"min": torch.tensor(v["min"]), "max": torch.tensor(v["max"])}
                for name, v in self.metadata["normalizer"].items()
            }
        ends = self.metadata["episode_ends"]
        rows = torch.cat([torch.arange(0 if e == 0 else ends[e - 1], ends[e]) for e in episodes])
        out = {}
        for name in self.metadata["normalizer"]:
            key = name_key(name)
            value = self.storage._storage.get(key)[rows].float()
            bad = ~torch.isfinite(value).reshape(value.shape[0], -1).all(-1)
            if bad.any():
                row = int(rows[bad.nonzero()[0]])
                episode = int(np.searchsorted(np.asarray(ends), row, side="right"))
                raise DatasetError(
                    f"{self.root}: key {name!r} is not finite (NaN or inf) at step {row} "
                    f"(episode {episode}); expected finite values for the normalizer"
                )
            value = value.reshape(-1, value.shape[-1]) if value.ndim > 1 else value.reshape(-1, 1)
            out[key] = {"min": value.amin(0), "max": value.amax(0)}
        return out


def load_demonstrations(
    root: str | os.PathLike,
    *,
    horizon: int,
    n_obs_steps: int = 1,
    n_action_steps: int | None = None,
    split: Literal["all", "train", "val"] = "all",
    val_ratio: float = 0.0,
    split_seed: int = 0,
    **kwargs,
) -> DemonstrationBuffer:
    """Opens a demonstration dataset as a :class:`DemonstrationBuffer` of windows.

    Args:
        root: the dataset directory.

    Keyword Args:
        horizon, n_obs_steps, n_action_steps: window geometry (``T``, ``To``, ``Ta``).
        split: ``"train"`` / ``"val"`` sample the episodes of :func:`split_episodes`
            (``val_ratio``, ``split_seed``); ``"all"`` every episode.
        **kwargs: the other keyword arguments of :class:`DemonstrationBuffer`
            (``batch_size``, ``prefetch``, ``seed``, ``transform``, ...).

    Examples:
        >>> # train = load_demonstrations(root, horizon=16, n_obs_steps=2, split="train",
        >>> #                             val_ratio=0.1, batch_size=128, prefetch=4)
        >>> # policy.set_normalization(train.normalizer_stats())
    """
    if split not in ("all", "train", "val"):
        raise ValueError(f"split: got {split!r}, expected 'all', 'train' or 'val'")
    episodes = None
    if split != "all":
        meta = read_metadata(root)
        train, val = split_episodes(int(meta["num_episodes"]), val_ratio, split_seed)
        episodes = train if split == "train" else val
        if not episodes:
            raise ValueError(
                f"split {split!r}: no episode with val_ratio={val_ratio} of {meta['num_episodes']} episodes"
            )
    return DemonstrationBuffer(
        root,
        horizon=horizon,
        n_obs_steps=n_obs_steps,
        n_action_steps=n_action_steps,
        episodes=episodes,
        **kwargs,
    )
