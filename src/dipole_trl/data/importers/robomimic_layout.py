"""Reading a robomimic HDF5 file: its demos, checked, with their cameras.

robomimic's layout (``robomimic/scripts/dataset_states_to_obs.py`` writes it)::

    SRC.hdf5
    ├── data                       attrs: total, env_args (JSON)
    │   ├── demo_0                 attrs: num_samples, camera_info (JSON, files extracted with depth)
    │   │   ├── actions            float  [L, Da]
    │   │   ├── obs/<camera>_image uint8  [L, H, W, 3]   rendered upside down (OpenGL rows)
    │   │   ├── obs/<camera>_depth float  [L, H, W(, 1)] metres, upside down as the image
    │   │   ├── obs/robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, ...  [L, *]
    │   │   └── next_obs/...       (not read)
    │   ├── demo_1 ...
    └── mask/<filter>              demo names of a split (train, valid, 20_percent, ...)

Demos are sorted numerically (``demo_10`` after ``demo_9``). :func:`check_demo` checks
one demo whole before anything is written; what its arrays become is the importer's
(``robomimic.py``).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dipole_trl.data.importers.episode import DatasetImportError, check_finite, read_camera_info

__all__ = ["camera_names", "check_demo", "demo_names", "depth_frames", "open_file"]

_DEMO = re.compile(r"^demo_(\d+)$")


def _h5py():
    try:
        import h5py
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError("importing robomimic files needs h5py: pip install -e '.[data]'") from err
    return h5py


def open_file(src: str | os.PathLike):
    h5py = _h5py()
    if not Path(src).is_file():
        raise FileNotFoundError(f"{src}: no such robomimic file")
    try:
        return h5py.File(src, "r")
    except OSError as err:
        raise DatasetImportError(
            f"{src}: not a robomimic file: not HDF5 ({err}); expected an .hdf5 file with "
            "data/demo_N groups"
        ) from None


def demo_names(f, src) -> list[str]:
    if "data" not in f or not hasattr(f["data"], "keys"):
        raise DatasetImportError(
            f"{src}: not a robomimic file: no group 'data'; the file holds {sorted(f.keys())}"
        )
    names = [n for n in f["data"].keys() if _DEMO.match(n)]
    if not names:
        raise DatasetImportError(
            f"{src}: not a robomimic file: data/ holds no demo_N group ({sorted(f['data'].keys())[:10]})"
        )
    return sorted(names, key=lambda n: int(_DEMO.match(n).group(1)))


def camera_names(obs) -> list[str]:
    return sorted(k[: -len("_image")] for k in obs.keys() if k.endswith("_image"))


def depth_frames(ds) -> np.ndarray:
    x = np.asarray(ds[()])
    return x[..., 0] if x.ndim == 4 and x.shape[-1] == 1 else x


def check_demo(
    f, src, name: str, cameras: list[str], proprio: Sequence[str], with_depth: bool
) -> dict[str, Any]:
    """Every check of one demo; returns what the conversion needs (camera info parsed)."""
    where = f"{src}: data/{name}"
    demo = f["data"][name]
    if "actions" not in demo:
        raise DatasetImportError(f"{where}: missing key 'actions'; the demo holds {sorted(demo)}")
    if "obs" not in demo:
        raise DatasetImportError(f"{where}: missing group 'obs'; the demo holds {sorted(demo)}")
    obs = demo["obs"]
    length = demo["actions"].shape[0]
    if demo["actions"].ndim != 2 or length == 0:
        raise DatasetImportError(
            f"{where}/actions: got shape {list(demo['actions'].shape)}, expected [L, Da] with L >= 1"
        )
    need = [f"{c}_image" for c in cameras[:1]] + list(proprio)
    if with_depth:
        need += [f"{c}_depth" for c in cameras]
    for key in need:
        if key not in obs:
            raise DatasetImportError(
                f"{where}/obs: missing key {key!r}; the demo's obs holds {sorted(obs)}"
            )
    for key in need:
        if obs[key].shape[0] != length:
            raise DatasetImportError(
                f"{where}/obs/{key} has {obs[key].shape[0]} steps, actions has {length}; "
                "expected the same number of steps"
            )
    image = obs[f"{cameras[0]}_image"]
    if image.ndim != 4 or image.shape[-1] != 3 or image.dtype != np.uint8:
        raise DatasetImportError(
            f"{where}/obs/{cameras[0]}_image: got {image.dtype} {list(image.shape)}, expected "
            "uint8 [L, H, W, 3]"
        )
    check_finite(demo["actions"][()], f"{where}/actions")
    for key in proprio:
        check_finite(obs[key][()], f"{where}/obs/{key}")
    out: dict[str, Any] = {"length": length}
    if with_depth:
        for c in cameras:
            shape = obs[f"{c}_depth"].shape
            hw = tuple(shape[1:3])
            if len(shape) not in (3, 4) or (len(shape) == 4 and shape[-1] != 1):
                raise DatasetImportError(
                    f"{where}/obs/{c}_depth: got shape {list(shape)}, expected [L, H, W] or [L, H, W, 1]"
                )
            if hw != tuple(image.shape[1:3]):
                raise DatasetImportError(
                    f"{where}/obs/{c}_depth is {hw[0]}x{hw[1]}, obs/{cameras[0]}_image is "
                    f"{image.shape[1]}x{image.shape[2]}; expected the depth at the image's size"
                )
        raw = demo.attrs.get("camera_info")
        if raw is None:
            raise DatasetImportError(
                f"{where}: attrs['camera_info'] is missing: no intrinsics for cameras {cameras}; "
                "re-extract the file with depth (dataset_states_to_obs.py --depth) or import "
                "RGB-only (--no-depth)"
            )
        try:
            info = json.loads(raw if isinstance(raw, str) else bytes(raw).decode())
        except (ValueError, TypeError) as err:
            raise DatasetImportError(f"{where}: attrs['camera_info'] is not JSON ({err})") from None
        pairs = [read_camera_info(info, c, f"{where} attrs['camera_info']") for c in cameras]
        out["intrinsics"] = np.stack([p[0] for p in pairs])
        out["extrinsics"] = np.stack([p[1] for p in pairs])
    return out
