"""What a dataset directory offers a policy, and the episodes a run trains and validates on.

Any dataset this library writes (the benchmark's generator, the zarr, robomimic and
LeRobot importers) says in its ``metadata.json`` what a policy needs to be built for it;
:class:`DatasetLayout` reads that once::

    metadata.json                         DatasetLayout
    keys["observation.rgb"].shape  [3, S, S]  -> image_size S   (None: no RGB)
    keys["observation.point_cloud"] [N, 3]    -> num_points N   (None: no depth / points)
    normalizer["action"].min       [Da]       -> action_dim
    normalizer["observation.proprio"] [Dp]    -> proprio_dim
    info.workspace / convention / hole_filling / distortion -> camera (the runner's crop)
    info.task / level / variant               -> suite (a simulator of this library)
    info.splits                               -> splits (robomimic's mask/<filter>)

:func:`plan_episodes` chooses the episodes of a run: the held-out ones (validation), the
trained ones, and those too short to give one training window (dropped, and named).

Examples:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> from dipole_trl.data import DemonstrationWriter
    >>> from dipole_trl.keys import ACTION_KEY, PROPRIO_KEY, RGB_KEY
    >>> root = tempfile.mkdtemp()
    >>> with DemonstrationWriter(root) as w:
    ...     for L in (20, 3, 30, 25):
    ...         _ = w.add_episode(TensorDict({
    ...             RGB_KEY: torch.zeros(L, 3, 32, 32, dtype=torch.uint8),
    ...             PROPRIO_KEY: torch.randn(L, 5), ACTION_KEY: torch.randn(L, 7)}, [L]))
    >>> layout = DatasetLayout.read(root)
    >>> layout.image_size, layout.num_points, layout.action_dim, layout.proprio_dim
    (32, None, 7, 5)
    >>> plan = plan_episodes(layout, window=(2, 16, 8), val_episodes=1, seed=0)
    >>> plan.train, plan.val, plan.dropped
    ([0, 2], [3], {1: 3})
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dipole_trl.data.metadata import METADATA_FILE, key_name, read_metadata
from dipole_trl.keys import ACTION_KEY, DEPTH_KEY, POINT_CLOUD_KEY, PROPRIO_KEY, RGB_KEY

__all__ = ["DatasetLayout", "EpisodePlan", "VALID_SPLIT", "min_episode_length", "plan_episodes"]

#: The name of a dataset's held-out split (robomimic's ``mask/valid``), used for validation.
VALID_SPLIT = "valid"
#: The camera fields an importer records (``info``) and the deployment runner reads.
CAMERA_FIELDS = ("workspace", "convention", "hole_filling", "distortion")


@dataclass(frozen=True)
class DatasetLayout:
    """A dataset's sizes, modalities, camera and simulator, from its ``metadata.json``."""

    root: Path
    #: episodes stored, and each one's length in steps
    episode_lengths: tuple[int, ...]
    #: stored per-step keys, as the metadata names them (``"observation.rgb"``, ...)
    keys: tuple[str, ...]
    action_dim: int
    proprio_dim: int | None
    #: side of the square RGB image (``None``: no RGB stored)
    image_size: int | None
    #: points per frame (``None``: no point cloud stored)
    num_points: int | None
    #: ``{"task", "level", "variant"}`` when the data comes from (or was imported for) a
    #: simulator of this library; ``None`` otherwise
    suite: dict[str, Any] | None
    #: the camera options of the data (:data:`CAMERA_FIELDS`; ``None`` where unknown)
    camera: dict[str, Any]
    #: named splits of episode ids (robomimic's ``mask/<filter>``)
    splits: dict[str, list[int]] = field(default_factory=dict)
    #: where the data came from: the generator's task or an importer's source format
    source: str = ""
    #: why the dataset has no point cloud, as its importer recorded it
    point_cloud_note: str | None = None

    @property
    def num_episodes(self) -> int:
        return len(self.episode_lengths)

    @classmethod
    def read(cls, root: str | os.PathLike) -> DatasetLayout:
        """Reads ``root/metadata.json`` (:func:`~dipole_trl.data.read_metadata`'s checks).

        Raises:
            FileNotFoundError: ``root`` holds no dataset.
            ValueError: the metadata is damaged, holds no episode or no action, statistics
                that are not finite, or an image that is not square (each named, with the
                file).
        """
        root = Path(root)
        meta = read_metadata(root)
        where = root / METADATA_FILE
        if int(meta["num_episodes"]) == 0:
            raise ValueError(f"{where}: the dataset holds no episode")
        keys = meta["keys"]
        shape = lambda key: list(keys[key_name(key)]["shape"]) if key_name(key) in keys else None  # noqa: E731
        norm = meta.get("normalizer") or {}
        action = norm.get(key_name(ACTION_KEY))
        if shape(ACTION_KEY) is None or action is None:
            raise ValueError(f"{where}: no {key_name(ACTION_KEY)!r} stored; every dataset needs one")
        for name, entry in norm.items():  # a NaN or inf anywhere in the data shows here
            values = np.asarray([*entry.get("min", []), *entry.get("max", [])], dtype=np.float64)
            if not np.isfinite(values).all():
                raise ValueError(
                    f"{where}: normalizer[{name!r}] is not finite (min {entry.get('min')}, max "
                    f"{entry.get('max')}): the data holds NaN or inf; expected finite statistics"
                )
        rgb = shape(RGB_KEY)
        if rgb is not None and (len(rgb) != 3 or rgb[1] != rgb[2]):
            raise ValueError(
                f"{where}: keys[{key_name(RGB_KEY)!r}] has shape {rgb}, expected a square "
                "image [3, S, S] (the importers store the centre square)"
            )
        points = shape(POINT_CLOUD_KEY)
        proprio = norm.get(key_name(PROPRIO_KEY))
        info = meta.get("info") or {}
        source = info.get("source_format") or (
            f"generated ({info['task']} {info.get('level')})" if info.get("task") else "unknown"
        )
        splits = {str(k): [int(i) for i in v] for k, v in (info.get("splits") or {}).items()}
        return cls(
            root=root,
            episode_lengths=tuple(int(n) for n in meta["episode_lengths"]),
            keys=tuple(keys),
            action_dim=len(action["min"]),
            proprio_dim=None if proprio is None else len(proprio["min"]),
            image_size=None if rgb is None else int(rgb[1]),
            num_points=None if points is None else int(points[0]),
            suite=suite_of(info),
            camera={name: info.get(name) for name in CAMERA_FIELDS},
            splits=splits,
            source=str(source),
            point_cloud_note=info.get("point_cloud"),
        )

    def policy_fields(self) -> dict[str, int]:
        """The policy config fields the data fixes: ``image_size`` and ``num_points`` where
        stored (the action and proprio sizes come from the statistics, as for every run)."""
        out = {}
        if self.image_size is not None:
            out["image_size"] = self.image_size
        if self.num_points is not None:
            out["num_points"] = self.num_points
        return out

    def check_policy(self, policy_cfg) -> None:
        """Refuses a policy that reads what the dataset does not hold, or at another size.

        Args:
            policy_cfg: a :class:`~dipole_trl.configs.policy.PolicyConfig`.

        Raises:
            ValueError: names the dataset, the model, the missing key (with the importer's
                reason, e.g. "RGB-only import") or the field, both values and the fix.
        """
        missing = [key_name(k) for k in policy_cfg.observation_keys if key_name(k) not in self.keys]
        if missing:
            why = []
            if key_name(POINT_CLOUD_KEY) in missing:
                why.append(
                    "a point-cloud model needs depth and camera parameters at import"
                    + (f" ({self.point_cloud_note})" if self.point_cloud_note else "")
                )
            if key_name(RGB_KEY) in missing:
                why.append("an image model needs the RGB frames")
            if key_name(DEPTH_KEY) in missing:
                why.append("an RGB-D model needs the depth maps stored")
            raise ValueError(
                f"{self.root}: model {policy_cfg.model!r} reads {missing}, which the dataset does "
                f"not hold (it holds {sorted(self.keys)}); " + "; ".join(why)
            )
        for name, value in self.policy_fields().items():
            reads = policy_cfg.uses_rgb if name == "image_size" else policy_cfg.uses_points
            if reads and getattr(policy_cfg, name) != value:
                raise ValueError(
                    f"--{name.replace('_', '-')}: got {getattr(policy_cfg, name)}, but the dataset "
                    f"{self.root} stores {value} ({name} comes from the data; leave the flag out)"
                )


def min_episode_length(window: Sequence[int]) -> int:
    """The shortest episode that gives one training window of ``(To, T, Ta)``.

    Windows are Diffusion Policy's: padded by ``To - 1`` steps before and ``Ta - 1`` after
    (:class:`~dipole_trl.data.WindowSampler`), so an episode of ``L`` steps gives
    ``L - T + Ta + To - 1`` windows; shorter ones than ``horizon`` still train, padded.

    Examples:
        >>> min_episode_length((1, 16, 8))  # the quick preset
        9
    """
    to, horizon, ta = (int(v) for v in window)
    return horizon - ta - to + 2


@dataclass(frozen=True)
class EpisodePlan:
    """The episodes of a run: trained on, held out for validation, dropped (too short)."""

    train: list[int]
    val: list[int]
    #: episode id -> its length, for episodes that give no training window
    dropped: dict[int, int]
    #: how the held-out episodes were chosen (said in the run's results)
    val_rule: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "train": list(self.train),
            "val": list(self.val),
            "dropped": {str(k): v for k, v in self.dropped.items()},
            "val_rule": self.val_rule,
        }


def plan_episodes(
    layout: DatasetLayout,
    *,
    window: Sequence[int],
    num_demos: int | None = None,
    val_episodes: int = -1,
    val_ratio: float = 0.1,
    seed: int = 42,
) -> EpisodePlan:
    """Chooses the episodes a run on ``layout`` trains and validates on.

    1. Episodes too short for one window (:func:`min_episode_length`) are dropped: they
       cannot be trained on, and the plan names them (id and length).
    2. Held out: ``val_episodes`` of the others when ``>= 0``; with ``-1`` (auto) the
       dataset's ``"valid"`` split (robomimic's ``mask/valid``) where it has one, else
       ``round(n * val_ratio)`` (at least 1 when ``val_ratio > 0`` and two episodes are
       left), drawn with ``seed`` as Diffusion Policy's ``get_val_mask`` draws them.
    3. Trained on: the rest, the first ``num_demos`` of them when given.

    Raises:
        ValueError: more held-out episodes than leave one to train on, or fewer trainable
            episodes than ``num_demos``; the message names the flag, the counts and the
            dropped episodes.
    """
    shortest = min_episode_length(window)
    lengths = layout.episode_lengths
    dropped = {e: n for e, n in enumerate(lengths) if n < shortest}
    usable = [e for e in range(len(lengths)) if e not in dropped]
    note = (
        f"; {len(dropped)} episode(s) {sorted(dropped)} are shorter than the {shortest} steps "
        f"a window of (n_obs_steps, horizon, n_action_steps) = {tuple(window)} needs and are not used"
        if dropped
        else ""
    )
    if not usable:
        raise ValueError(f"{layout.root}: no episode gives a training window{note}")
    if val_episodes >= 0:
        n_val, rule = val_episodes, f"--val-episodes {val_episodes}, drawn with seed {seed}"
        if n_val >= len(usable):
            raise ValueError(
                f"--val-episodes {val_episodes}: the dataset {layout.root} has {len(usable)} "
                f"usable episode(s){note}; at least one must remain for training"
            )
        val = _draw(usable, n_val, seed)
    elif VALID_SPLIT in layout.splits:
        val = sorted(e for e in layout.splits[VALID_SPLIT] if e in set(usable))
        rule = f"the dataset's {VALID_SPLIT!r} split"
        if len(val) >= len(usable):
            raise ValueError(
                f"{layout.root}: its {VALID_SPLIT!r} split holds every usable episode "
                f"({len(usable)}){note}; pass --val-episodes N to hold out fewer"
            )
    else:
        if not (math.isfinite(val_ratio) and 0.0 <= val_ratio < 1.0):
            raise ValueError(f"--val-ratio: got {val_ratio}, expected 0 <= ratio < 1")
        n_val = 0
        if val_ratio > 0 and len(usable) >= 2:
            n_val = min(max(1, round(len(usable) * val_ratio)), len(usable) - 1)
        val, rule = _draw(usable, n_val, seed), f"--val-ratio {val_ratio}, drawn with seed {seed}"
    train = [e for e in usable if e not in set(val)]
    if num_demos is not None:
        if len(train) < num_demos:
            raise ValueError(
                f"--num-demos {num_demos}: the dataset {layout.root} holds {len(lengths)} "
                f"episode(s), {len(val)} held out for validation{note}, leaving {len(train)} to "
                f"train on; pass --num-demos {len(train)} or fewer (or leave it out: all of them)"
            )
        train = train[:num_demos]
    return EpisodePlan(train=train, val=val, dropped=dropped, val_rule=rule)


def _draw(ids: Sequence[int], n: int, seed: int) -> list[int]:
    if n <= 0:
        return []
    picks = np.random.default_rng(seed).choice(len(ids), size=n, replace=False)
    return sorted(int(ids[i]) for i in picks)


def suite_of(info: Mapping[str, Any]) -> dict[str, Any] | None:
    """``{"task", "level", "variant"}`` of a metadata ``info``, or ``None``."""
    if not info.get("task"):
        return None
    return {"task": info["task"], "level": info.get("level"), "variant": info.get("variant")}
