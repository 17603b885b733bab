"""The data layout of dipole_trl, drawn once.

Every module, loss, transform, buffer and environment of the library reads and writes
the keys below by default; each of them takes a keyword argument to override its keys.

Shape letters (used in every docstring of the package)::

    *B   any batch dimensions (none, [4], [2, 3], ...)
    To   observation history length, ``n_obs_steps`` (paper: 3)
    T    predicted action horizon, ``horizon`` (paper: 8)
    Ta   executed action steps, ``n_action_steps`` (paper: 4)
    Da   action dimension (paper: 9 = end-effector position 3 + quaternion 4 + fingers 2)
    Dp   proprioception dimension
    H, W image height and width (paper: 256 x 256)
    N    points per point cloud (paper: 4,096)

A policy input / demonstration sample (``TensorDict`` with ``batch_size=[*B]``)::

    TensorDict
    ├── "observation"
    │   ├── "rgb"            uint8    [*B, To, 3, H, W]  RGB frame, 0..255
    │   ├── "depth"          float32  [*B, To, H, W]     metres along the optical axis
    │   ├── "point_cloud"    float32  [*B, To, N, 3]     world frame, metres
    │   ├── "point_color"    float32  [*B, To, N, 3]     RGB of each point, 0..1 (early fusion)
    │   ├── "proprio"        float32  [*B, To, Dp]       end-effector pose, finger positions
    │   ├── "intrinsics"     float32  [*B, To, 3, 3]     pinhole camera matrix K
    │   └── "extrinsics"     float32  [*B, To, 4, 4]     camera-to-world transform
    ├── "action"             float32  [*B, T, Da]        training target chunk
    └── "action_is_pad"      bool     [*B, T]            True where the target is padding

What a policy writes::

    ├── "action_pred"        float32  [*B, T, Da]        the whole denoised chunk
    └── "action_chunk"       float32  [*B, Ta, Da]       steps To-1 .. To-1+Ta-1 of it, to
                                                         execute (the evaluation's
                                                         lockstep loop, or TorchRL's
                                                         MultiStepActorWrapper, maps
                                                         ``"action_chunk"`` to ``"action"``)

In an environment the per-step entries have no ``To`` dimension (``"rgb"`` is
``[*B, 3, H, W]``, ``"action"`` is ``[*B, Da]``); history stacking adds it. The evaluation
env and DART data add ``"step_count"`` int64 ``[*B, 1]`` (TorchRL's ``StepCounter``).
A stored demonstration step also carries TorchRL's trajectory markers, ``"episode"``
int64 ``[L]`` and ``("next", "done")`` bool ``[L, 1]``, so that a stock ``SliceSampler``
finds the episodes of a dataset's storage by itself.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from dipole_trl.keys import RGB_KEY, PROPRIO_KEY, validate_entry
    >>> td = TensorDict({RGB_KEY: torch.zeros(4, 3, 3, 32, 32, dtype=torch.uint8)}, [4])
    >>> validate_entry(td, RGB_KEY, dtype=torch.uint8, trailing=(3, 3, None, None))
    torch.Size([4, 3, 3, 32, 32])
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the key names are read by the torch-free configs; torch only to validate
    import torch
    from tensordict import TensorDictBase
    from tensordict.utils import NestedKey

__all__ = [
    "OBS_KEY",
    "RGB_KEY",
    "DEPTH_KEY",
    "POINT_CLOUD_KEY",
    "POINT_COLOR_KEY",
    "PROPRIO_KEY",
    "INTRINSICS_KEY",
    "EXTRINSICS_KEY",
    "ACTION_KEY",
    "ACTION_PAD_KEY",
    "ACTION_PRED_KEY",
    "ACTION_CHUNK_KEY",
    "STEP_COUNT_KEY",
    "EPISODE_KEY",
    "NEXT_DONE_KEY",
    "validate_entry",
]

OBS_KEY = "observation"
RGB_KEY = (OBS_KEY, "rgb")
DEPTH_KEY = (OBS_KEY, "depth")
POINT_CLOUD_KEY = (OBS_KEY, "point_cloud")
POINT_COLOR_KEY = (OBS_KEY, "point_color")
PROPRIO_KEY = (OBS_KEY, "proprio")
INTRINSICS_KEY = (OBS_KEY, "intrinsics")
EXTRINSICS_KEY = (OBS_KEY, "extrinsics")

ACTION_KEY = "action"
ACTION_PAD_KEY = "action_is_pad"
ACTION_PRED_KEY = "action_pred"
ACTION_CHUNK_KEY = "action_chunk"

#: Steps since the episode's reset, int64 ``[*B, 1]`` (TorchRL's ``StepCounter``).
STEP_COUNT_KEY = "step_count"
#: Trajectory markers of a stored demonstration step, what TorchRL's ``SliceSampler``
#: reads by default: the dataset's episode index, int64 ``[L]``, and True on an
#: episode's last step, bool ``[L, 1]`` (``DemonstrationWriter`` writes both and
#: ``STEP_COUNT_KEY``).
EPISODE_KEY = "episode"
NEXT_DONE_KEY = ("next", "done")


def validate_entry(
    tensordict: TensorDictBase,
    key: NestedKey,
    *,
    dtype: torch.dtype | Sequence[torch.dtype] | None = None,
    trailing: Sequence[int | None] = (),
    batch_shape: torch.Size | None = None,
    layout: str | None = None,
) -> torch.Size:
    """Checks one entry of a tensordict and returns its shape.

    Args:
        tensordict: the input.
        key: the entry to check.

    Keyword Args:
        dtype: the accepted dtype (or dtypes); ``None`` accepts any floating dtype.
        trailing: the expected trailing dimensions; ``None`` accepts any size there.
        batch_shape: the expected leading dimensions; defaults to
            ``tensordict.batch_size``.
        layout: the entry's layout in shape letters (``"[*B, To, 3, H, W]"``), quoted
            in the error message.

    Raises:
        KeyError: the key is missing (the message lists the keys that are present).
        ValueError: the shape differs (the message shows what came and what was expected).
        TypeError: the dtype differs.
    """
    import torch

    value = tensordict.get(key, default=None)
    if value is None:
        present = ", ".join(
            sorted(str(k) for k in tensordict.keys(include_nested=True, leaves_only=True))
        )
        raise KeyError(f"missing key {key!r}; the input holds: {present}")
    batch_shape = tensordict.batch_size if batch_shape is None else torch.Size(batch_shape)
    expected = (
        "["
        + ", ".join(
            [*(str(d) for d in batch_shape), *("*" if d is None else str(d) for d in trailing)]
        )
        + "]"
    )
    shape = value.shape
    ok = len(shape) == len(batch_shape) + len(trailing) and shape[: len(batch_shape)] == batch_shape
    if ok:
        ok = all(e is None or s == e for s, e in zip(shape[len(batch_shape) :], trailing))
    if not ok:
        raise ValueError(
            f"key {key!r}: got shape {list(shape)}, expected {expected} "
            f"(batch {list(batch_shape)} then {len(trailing)} data dimensions"
            + (f", layout {layout})" if layout else ")")
        )
    if dtype is None:
        if not value.dtype.is_floating_point:
            raise TypeError(f"key {key!r}: got dtype {value.dtype}, expected a floating dtype")
    else:
        accepted = (dtype,) if isinstance(dtype, torch.dtype) else tuple(dtype)
        if value.dtype not in accepted:
            raise TypeError(
                f"key {key!r}: got dtype {value.dtype}, expected "
                + " or ".join(str(d) for d in accepted)
            )
    return shape
