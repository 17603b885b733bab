"""A robot's raw observation -> the per-step entries a policy reads, checked by name.

:class:`ObservationReader` is the camera side of :class:`~dipole_trl.deploy.PolicyRunner`:
it reads each entry of an observation (a dict or an env's TensorDict; plain names or
``("observation", name)``), checks its dtype, shape and values against the checkpoint's
sizes, and turns the frames into the policy's image and point cloud through the
:class:`~dipole_trl.transforms.CameraPipeline` the importers use::

    "proprio"      float  [Dp]                        -> "proprio" [Dp] (finite, or refused)
    "rgb"          uint8  [3, H, W] or [H, W, 3]      -> "rgb" uint8 [3, S, S]
    "depth"        float  [H, W] or [V, H, W] metres  -> "points" [N, 3] (with the cameras;
    "intrinsics"   float  [3, 3] or [V, 3, 3]            V views fused), "depth" [S, S]
    "extrinsics"   float  [4, 4] or [V, 4, 4]            (policies reading the depth image)
    "point_cloud"  float  [N, 3]   instead of depth + cameras, if computed upstream

A depth frame without a valid pixel (a camera dropout) is not refused: it warns once per
dropout and is counted in :attr:`ObservationReader.empty_frames`. :func:`training_camera`
finds the camera options a checkpoint's training data had, for the runner's default
pipeline.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dipole_trl.keys import OBS_KEY
from dipole_trl.transforms.frame_ops import square_depth
from dipole_trl.transforms.real_camera import CameraPipeline

__all__ = ["ObservationReader", "training_camera"]

logger = logging.getLogger(__name__)


def _entry(obs: Mapping, name: str):
    """``obs[name]`` or ``obs[("observation", name)]`` (a dict or an env's TensorDict)."""
    for key in (name, (OBS_KEY, name)):
        try:
            value = obs.get(key, None) if hasattr(obs, "get") else None
        except (KeyError, TypeError):
            value = None
        if value is not None:
            return value
    return None


def _keys_of(obs: Mapping) -> list[str]:
    try:
        return sorted(str(k) for k in obs.keys(True, True))  # a TensorDict
    except TypeError:
        return sorted(str(k) for k in obs.keys())


def _array(value) -> np.ndarray:
    return value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)


class ObservationReader:
    """Checks a robot's raw observations and turns them into a policy's per-step entries.

    Args:
        camera: the :class:`~dipole_trl.transforms.CameraPipeline` turning frames into
            the image and the point cloud.

    Keyword Args:
        image_size, num_points, proprio_dim: the checkpoint's sizes (``S``, ``N``, ``Dp``).
        uses_rgb, uses_points, uses_depth: which modalities the policy reads.

    Attributes:
        empty_frames: depth frames without a valid pixel so far (camera dropouts).

    Examples:
        >>> from dipole_trl.transforms import CameraPipeline
        >>> read = ObservationReader(CameraPipeline(32, 64), image_size=32, num_points=64,
        ...                          proprio_dim=3, uses_rgb=True, uses_points=False)
        >>> frame = read({"rgb": torch.zeros(48, 64, 3, dtype=torch.uint8),
        ...               "proprio": torch.zeros(3)})
        >>> {k: list(v.shape) for k, v in frame.items()}
        {'proprio': [3], 'rgb': [3, 32, 32]}
    """

    def __init__(
        self,
        camera: CameraPipeline,
        *,
        image_size: int,
        num_points: int,
        proprio_dim: int,
        uses_rgb: bool,
        uses_points: bool,
        uses_depth: bool = False,
    ) -> None:
        self.camera = camera
        self.image_size, self.num_points, self.proprio_dim = image_size, num_points, proprio_dim
        self.uses_rgb, self.uses_points, self.uses_depth = uses_rgb, uses_points, uses_depth
        #: depth frames without a valid pixel so far (camera dropouts; warned once each)
        self.empty_frames = 0
        self._in_dropout = False

    def __call__(self, obs: Mapping, step: int = 0) -> dict[str, torch.Tensor]:
        """One observation -> the per-step entries of the policy, checked by name.

        ``step`` (the control step of the episode) is named in a dropout's warning.
        Returns ``{"proprio": [Dp], "rgb": uint8 [3, S, S], "points": [N, 3],
        "depth": [S, S]}``, each entry only where the policy reads it.
        """
        frame: dict[str, torch.Tensor] = {}
        proprio = _entry(obs, "proprio")
        if proprio is None:
            raise KeyError(f"observation: missing 'proprio'; got {_keys_of(obs)}")
        p = torch.as_tensor(_array(proprio))
        if not p.dtype.is_floating_point or p.shape != (self.proprio_dim,):
            raise ValueError(
                f"observation 'proprio': got {p.dtype} {list(p.shape)}, expected float "
                f"[{self.proprio_dim}] (the checkpoint's proprio_dim)"
            )
        bad = ~torch.isfinite(p)
        if bad.any():
            raise ValueError(
                f"observation 'proprio': {int(bad.sum())} of {self.proprio_dim} values are not "
                f"finite (index {bad.nonzero().flatten().tolist()}: "
                f"{p[bad].tolist()}); expected finite values (a sensor fault must stop the "
                "robot, not reach the policy)"
            )
        frame["proprio"] = p.float()
        rgb = _entry(obs, "rgb")
        if self.uses_rgb or (rgb is not None and self.uses_points):
            if rgb is None:
                raise KeyError(
                    f"observation: missing 'rgb' (the policy reads RGB); got {_keys_of(obs)}"
                )
            r = _array(rgb)
            ok = r.dtype == np.uint8 and (
                (r.ndim == 3 and 3 in (r.shape[0], r.shape[-1]))
                or (r.ndim == 4 and 3 in (r.shape[1], r.shape[-1]))
            )
            if not ok:
                raise ValueError(
                    f"observation 'rgb': got {r.dtype} {list(r.shape)}, expected uint8 [3, H, W] "
                    f"or [H, W, 3] (resized by the runner to the checkpoint's {self.image_size} px)"
                )
        if self.uses_depth:
            depth = _entry(obs, "depth")
            if depth is None:
                raise KeyError(
                    f"observation: missing 'depth' (the policy reads the depth image); got "
                    f"{_keys_of(obs)}"
                )
            d = _array(depth)
            if d.ndim not in (2, 3) or not np.issubdtype(d.dtype, np.floating):
                raise ValueError(
                    f"observation 'depth': got {d.dtype} {list(d.shape)}, expected float "
                    "[H, W] or [V, H, W] metres"
                )
            d = d[self.camera.rgb_camera] if d.ndim == 3 else d
            if not self.uses_points:  # else checked once, with the cameras, below
                self._check_dropout(d, step)
            frame["depth"] = torch.from_numpy(square_depth(d, self.image_size))
        if self.uses_points:
            given = _entry(obs, "point_cloud")
            if given is not None and _entry(obs, "depth") is None:
                pts = torch.as_tensor(_array(given))
                if pts.shape != (self.num_points, 3) or not pts.dtype.is_floating_point:
                    raise ValueError(
                        f"observation 'point_cloud': got {pts.dtype} {list(pts.shape)}, expected "
                        f"float [{self.num_points}, 3] (the checkpoint's num_points)"
                    )
                if not torch.isfinite(pts).all():
                    raise ValueError(
                        f"observation 'point_cloud': {int((~torch.isfinite(pts)).any(-1).sum())} "
                        f"of {self.num_points} points are not finite; expected finite points"
                    )
                frame["points"] = pts.float()
            else:
                parts = {n: _entry(obs, n) for n in ("depth", "intrinsics", "extrinsics")}
                missing = [n for n, v in parts.items() if v is None]
                if missing:
                    raise KeyError(
                        f"observation: missing {missing} (the policy reads a point cloud: give "
                        f"depth + intrinsics + extrinsics, or 'point_cloud'); got {_keys_of(obs)}"
                    )
                d = _array(parts["depth"])
                if d.ndim not in (2, 3) or not np.issubdtype(d.dtype, np.floating):
                    raise ValueError(
                        f"observation 'depth': got {d.dtype} {list(d.shape)}, expected float "
                        "[H, W] or [V, H, W] metres"
                    )
                k, e = _array(parts["intrinsics"]), _array(parts["extrinsics"])
                lead = tuple(d.shape[:-2])
                for name, value, shape in (("intrinsics", k, (3, 3)), ("extrinsics", e, (4, 4))):
                    if value.shape != (*lead, *shape):
                        raise ValueError(
                            f"observation {name!r}: got {list(value.shape)}, expected "
                            f"{[*lead, *shape]} for depth {list(d.shape)}"
                        )
                self._check_dropout(d, step)
                if rgb is not None:
                    image, points = self.camera(_array(rgb), d, k, e)
                    frame["rgb"] = image
                else:
                    points = self.camera.points(d, k, e)
                frame["points"] = points
        if self.uses_rgb and "rgb" not in frame:
            r = _array(rgb)
            frame["rgb"] = self.camera.image(r[self.camera.rgb_camera] if r.ndim == 4 else r)
        return frame

    def _check_dropout(self, depth: np.ndarray, step: int) -> None:
        """Warns at the first frame of a camera dropout: a depth frame without a valid pixel.

        Valid: finite and in the camera's ``(min_depth, max_depth]``. Such a frame gives an
        all-zero point cloud (and an empty depth image); the policy would act on it
        silently. Each dropout warns once, with the count of valid pixels; every empty
        frame is counted in :attr:`empty_frames`.
        """
        lo, hi = self.camera.min_depth, self.camera.max_depth
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(depth) & (depth > lo)
            if hi is not None:
                valid &= depth <= hi
        count = int(valid.sum())
        if count:
            self._in_dropout = False
            return
        self.empty_frames += 1
        if not self._in_dropout:
            self._in_dropout = True
            logger.warning(
                "depth frame at step %d has %d valid pixels of %d (finite, in (%s, %s] m): "
                "camera dropout, the policy acts on an empty point cloud; later empty frames "
                "of this dropout are counted in PolicyRunner.empty_frames",
                step,
                count,
                valid.size,
                lo,
                hi,
            )


def training_camera(state: Mapping) -> dict[str, Any]:
    """The camera options of a checkpoint's training data, where known (else ``{}``).

    ``workspace`` and ``convention`` (and an importer's ``hole_filling``, ``distortion``):
    from the checkpoint's ``extra["camera"]``, else the ``metadata.json`` of the dataset
    it names, else its config's benchmark task.
    """
    from dipole_trl.data.metadata import METADATA_FILE, read_metadata

    extra = state.get("extra") or {}
    if extra.get("camera"):  # recorded with the weights by the training job
        return dict(extra["camera"])
    dataset = extra.get("dataset")
    if dataset and (Path(dataset) / METADATA_FILE).is_file():
        info = read_metadata(dataset).get("info", {})
        keys = ("workspace", "convention", "hole_filling", "distortion")
        return {k: info.get(k) for k in keys}
    task = (state.get("config") or {}).get("task")
    if task:
        from dipole_trl.envs import task_class

        try:
            return {
                "workspace": [list(b) for b in task_class(task).WORKSPACE],
                "convention": "opengl",
            }
        except ValueError:
            pass
    return {}
