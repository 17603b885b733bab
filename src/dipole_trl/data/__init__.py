"""Demonstration datasets: on-disk TorchRL replay buffers of whole episodes.

Writing (one process; appends are atomic, a restarted writer resumes)::

    DemonstrationWriter(root: str | os.PathLike, *, metadata: dict | None = None,
                        capacity: int = 100_000,
                        stats_keys=(ACTION_KEY, PROPRIO_KEY, POINT_CLOUD_KEY))
        .num_episodes -> int                 episodes committed (resume from here)
        .num_steps -> int
        .add_episode(episode: TensorDict, *, info: dict | None = None) -> int
                 episode: batch_size [L], per-step entries RGB_KEY uint8 [L, 3, H, W],
                 DEPTH_KEY [L, H, W], INTRINSICS_KEY [L, 3, 3], EXTRINSICS_KEY [L, 4, 4],
                 POINT_CLOUD_KEY [L, N, 3], PROPRIO_KEY [L, Dp], ACTION_KEY [L, Da]
                 (only ACTION_KEY is required; extra entries are kept; "next" is dropped)
        .close() / context manager

Reading (any number of processes; the memmap files are mapped, not copied)::

    load_demonstrations(root, *, horizon: int, n_obs_steps: int = 1,
                        n_action_steps: int | None = None,
                        split: "all" | "train" | "val" = "all", val_ratio: float = 0.0,
                        split_seed: int = 0, batch_size=None, prefetch=None, seed=None,
                        transform=None, obs_keys=None, with_replacement=False) -> DemonstrationBuffer
    DemonstrationBuffer (a TensorDictReplayBuffer)
        .sample() -> TensorDict [B]: obs keys [B, To, ...], ACTION_KEY [B, T, Da],
                     ACTION_PAD_KEY bool [B, T], "index" [B, T]
        .normalizer_stats(*, recompute=False) -> {key: {"min": Tensor, "max": Tensor}}
        .episode(i) -> TensorDict [L]; .metadata; .num_episodes; .episodes

Importing Diffusion Policy / DP3 zarr stores::

    import_zarr(src, dst, *, arrays=DEFAULT_ARRAYS, require=("action", "state"),
                metadata=None, progress=True) -> int   (episodes in dst)
    python -m dipole_trl.data.import_zarr SRC DST [--require img,state,action] [--no-progress]

``docs/data.md`` describes the directory layout, the metadata schema and the padding.
"""

import importlib

from dipole_trl.data.buffer import DemonstrationBuffer, load_demonstrations, split_episodes
from dipole_trl.data.metadata import SCHEMA_VERSION, read_metadata
from dipole_trl.data.windows import WindowSampler, WindowStorage
from dipole_trl.data.writer import DemonstrationWriter

__all__ = [
    "DemonstrationBuffer",
    "DemonstrationWriter",
    "SCHEMA_VERSION",
    "WindowSampler",
    "WindowStorage",
    "ZarrImportError",
    "import_zarr",
    "load_demonstrations",
    "read_metadata",
    "split_episodes",
]

# The importers load on first use: they need tqdm and the data extra, and the buffer
# alone serves the GPU benchmark on a machine with torch only.
_IMPORTERS = dict.fromkeys(["ZarrImportError", "import_zarr"], "dipole_trl.data.importers.zarr")


def __getattr__(name: str):
    if name in _IMPORTERS:
        return getattr(importlib.import_module(_IMPORTERS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
