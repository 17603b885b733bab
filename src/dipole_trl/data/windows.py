"""Diffusion Policy windows of a demonstration dataset: which rows a window holds, and reading them.

Timing of one sample (``n_obs_steps = To = 2``, ``horizon = T = 8``, current step ``t``)::

    step       t-1   t    t+1  t+2  t+3  t+4  t+5  t+6
    obs        [o    o]                                   -> [B, To, ...]
    action     [a    a    a    a    a    a    a    a]     -> [B, T, Da]
    executed         [a    a    a    a]                   (n_action_steps = Ta = 4)

Windows never cross an episode. Window starts run from ``-(To - 1)`` to
``L - T + pad_after`` (``pad_after = Ta - 1``; Diffusion Policy's ``SequenceSampler``
with ``pad_before = To - 1``, ``pad_after = Ta - 1``): a slot before the first step
repeats the first frame, a slot after the last step repeats the last frame, and
``ACTION_PAD_KEY`` (bool ``[B, T]``) is True on those slots.

:class:`WindowSampler` draws the ``[B, T]`` storage indices of windows (and the pad mask);
:class:`WindowStorage` answers such an index with only the entries a window needs. The
replay buffer that holds both is :class:`~dipole_trl.data.DemonstrationBuffer`
(``buffer.py``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey
from torchrl.data import LazyMemmapStorage
from torchrl.data.replay_buffers.samplers import Sampler

from dipole_trl.keys import ACTION_KEY, ACTION_PAD_KEY

__all__ = ["WindowSampler", "WindowStorage"]


class WindowSampler(Sampler):
    """Samples Diffusion Policy windows: ``[B, T]`` storage indices, clamped to episodes.

    TorchRL's ``SliceSampler`` falls short here: it never pads before a window (Diffusion
    Policy repeats the first frame for the ``To - 1`` history slots), ``span=int`` fails
    on episodes of different lengths, and its ``_finalize_index`` reads whole rows, images
    included, to find done flags (about half the throughput). This sampler precomputes
    every window of the chosen episodes from ``episode_ends`` and clamps indices instead.

    Args:
        episode_ends: cumulative episode ends in the storage (``metadata["episode_ends"]``).

    Keyword Args:
        horizon: ``T``, steps per window.
        n_obs_steps: ``To``; sets ``pad_before = To - 1``.
        n_action_steps: ``Ta``; sets ``pad_after = Ta - 1`` (default ``T - To``, i.e. every
            step of an episode is the current step of a window).
        episodes: episode ids to sample from (default: all).
        pad_key: info entry of the action pad mask (the replay buffer writes it into the
            sample).
        with_replacement: ``False`` walks a fresh random permutation of all windows per epoch
            (like a shuffled DataLoader); ``True`` draws windows independently.
        seed: seeds the sampler's generator.
    """

    def __init__(
        self,
        episode_ends: Sequence[int],
        *,
        horizon: int,
        n_obs_steps: int = 1,
        n_action_steps: int | None = None,
        episodes: Sequence[int] | None = None,
        pad_key: NestedKey = ACTION_PAD_KEY,
        with_replacement: bool = False,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        if horizon < 1 or not 1 <= n_obs_steps <= horizon:
            raise ValueError(
                f"horizon / n_obs_steps: got {horizon} / {n_obs_steps}, expected 1 <= n_obs_steps <= horizon"
            )
        n_action_steps = horizon - n_obs_steps + 1 if n_action_steps is None else n_action_steps
        if not 1 <= n_action_steps <= horizon - n_obs_steps + 1:
            raise ValueError(
                f"n_action_steps: got {n_action_steps}, expected 1..{horizon - n_obs_steps + 1} "
                f"(horizon {horizon} - n_obs_steps {n_obs_steps} + 1)"
            )
        self.horizon, self.n_obs_steps, self.n_action_steps = horizon, n_obs_steps, n_action_steps
        self.pad_before, self.pad_after = n_obs_steps - 1, n_action_steps - 1
        self.pad_key = pad_key
        self.with_replacement = with_replacement
        ends = torch.as_tensor(list(episode_ends), dtype=torch.long)
        starts = torch.cat([torch.zeros(1, dtype=torch.long), ends[:-1]])
        episodes = list(range(len(ends))) if episodes is None else list(episodes)
        ep_start, ep_len, offset = [], [], []
        for e in episodes:
            if not 0 <= e < len(ends):
                raise IndexError(
                    f"episodes: id {e} out of range, the dataset has {len(ends)} episodes"
                )
            length = int(ends[e] - starts[e])
            first, last = -self.pad_before, length - horizon + self.pad_after
            n = max(0, last - first + 1)
            ep_start.append(torch.full((n,), int(starts[e])))
            ep_len.append(torch.full((n,), length))
            offset.append(torch.arange(first, first + n))
        self.episodes = episodes
        self._ep_start = torch.cat(ep_start) if ep_start else torch.zeros(0, dtype=torch.long)
        self._ep_len = torch.cat(ep_len) if ep_len else torch.zeros(0, dtype=torch.long)
        self._offset = torch.cat(offset) if offset else torch.zeros(0, dtype=torch.long)
        self._arange = torch.arange(horizon)
        self._generator = torch.Generator()
        self._generator.manual_seed(int(torch.randint(2**62, ()).item()) if seed is None else seed)
        self._perm = torch.zeros(0, dtype=torch.long)
        self._cursor = 0

    def __len__(self) -> int:
        """Number of distinct windows."""
        return int(self._offset.numel())

    def window(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Storage indices ``[R, T]`` and pad mask ``[R, T]`` of window ids ``rows [R]``."""
        rel = self._offset[rows, None] + self._arange
        length = self._ep_len[rows, None]
        pad = (rel < 0) | (rel >= length)
        index = self._ep_start[rows, None] + torch.minimum(rel.clamp(min=0), length - 1)
        return index, pad

    def sample(self, storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        if len(self) == 0:
            raise RuntimeError(
                f"WindowSampler: no window of horizon {self.horizon} fits the {len(self.episodes)} "
                "selected episodes (too short or none)"
            )
        if self.with_replacement:
            rows = torch.randint(len(self), (batch_size,), generator=self._generator)
        else:
            parts, need = [], batch_size
            while need > 0:
                if self._cursor >= self._perm.numel():
                    self._perm = torch.randperm(len(self), generator=self._generator)
                    self._cursor = 0
                take = self._perm[self._cursor : self._cursor + need]
                self._cursor += take.numel()
                need -= take.numel()
                parts.append(take)
            rows = torch.cat(parts)
        index, pad = self.window(rows)
        return index, {self.pad_key: pad}

    def _empty(self) -> None:
        self._cursor = self._perm.numel()

    def state_dict(self) -> dict[str, Any]:
        return {
            "generator": self._generator.get_state(),
            "perm": self._perm,
            "cursor": self._cursor,
        }

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        # a CPU byte tensor and CPU indices, wherever the state was loaded to
        self._generator.set_state(state_dict["generator"].detach().to("cpu", torch.uint8))
        self._perm = state_dict["perm"].detach().to("cpu", torch.long)
        self._cursor = int(state_dict["cursor"])

    def dumps(self, path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        torch.save(self.state_dict(), path / "sampler_state.pt")

    def loads(self, path) -> None:
        self.load_state_dict(torch.load(Path(path) / "sampler_state.pt"))

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(windows={len(self)}, episodes={len(self.episodes)}, "
            f"horizon={self.horizon}, n_obs_steps={self.n_obs_steps}, n_action_steps={self.n_action_steps})"
        )


class WindowStorage(LazyMemmapStorage):
    """``LazyMemmapStorage`` that answers a ``[B, T]`` window index with only what is needed.

    Observation keys are read at the first ``To`` columns (``[B, To, ...]``), chunk keys
    (the action) at all ``T`` (``[B, T, ...]``); other keys are not read. A stock storage
    would read every key at ``[B, T]``: with ``T = 16, To = 2`` eight times the image bytes.
    Any other index (int, slice, 1-D) reads whole steps as usual.
    """

    def __init__(
        self,
        *args,
        n_obs_steps: int = 1,
        obs_keys: Sequence[NestedKey] = (),
        chunk_keys: Sequence[NestedKey] = (ACTION_KEY,),
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.n_obs_steps = n_obs_steps
        self.obs_keys = list(obs_keys)
        self.chunk_keys = list(chunk_keys)

    def get(self, index):
        if isinstance(index, torch.Tensor) and index.ndim == 2:
            store = self._storage
            obs_index = index[:, : self.n_obs_steps]
            out = {k: store.get(k)[obs_index] for k in self.obs_keys}
            out.update({k: store.get(k)[index] for k in self.chunk_keys})
            return TensorDict(out, [index.shape[0]])
        return super().get(index)
