"""Running a trained policy on a robot: one raw observation in, the next action out.

:class:`PolicyRunner` turns what a robot's sensors give at each control tick (an RGB
frame, a depth frame with its camera, the proprioception) into the observation history
the policy was trained on, and returns one action per call::

    act(obs) ─ CameraPipeline ─> rgb [3, S, S], points [N, 3] ─┐  (undistort, holes, INTER_AREA,
                                                               │   back-projection, FPS: the
    obs["proprio"] [Dp] ───────────────────────────────────────┤   importers' pipeline)
                                                               v
    EpisodeExecutor (B = 1): the history of To frames (after a reset: the first frame
    repeated), policy.encode (normalization) -> denoised chunk [T, Da] -> next action [Da]

The history and the chunk transitions are those of the simulation evaluation, the same
code: :class:`dipole_trl.executor.EpisodeExecutor`, whose docstring draws the modes:
``"plain"`` (execute the ``Ta`` actions of a chunk, then denoise the next one: what
``evaluate`` does by default), ``"ensemble"`` (ACT's temporal ensembling) and ``"async"``
(the next chunk denoised in a background thread while the current one executes).
The raw observation is checked and turned into the policy's entries by
:class:`~dipole_trl.deploy.observation.ObservationReader` (``observation.py``).

``evaluate(policy, ..., mode=...)`` runs the same modes in simulation (a launched async
chunk is computed at launch there); :func:`~dipole_trl.deploy.run_benchmark_episodes`
plays benchmark episodes through a runner from raw frames, action for action those of
the simulation evaluation (``tests/test_executor.py``).

Latency: :meth:`PolicyRunner.latency` reports the wall time of every :meth:`act` call
(mean, median, 95th percentile, max), the inference calls, and, for ``"async"``, the
stalls (a chunk ran out before the next was ready).
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
import torch
from tensordict import TensorDict

from dipole_trl.deploy.observation import ObservationReader, training_camera
from dipole_trl.executor import CHUNK_MODES, ChunkMode, EpisodeExecutor, default_replan_margin
from dipole_trl.keys import DEPTH_KEY, POINT_CLOUD_KEY, PROPRIO_KEY, RGB_KEY
from dipole_trl.transforms.point_cloud import CameraConvention, Workspace
from dipole_trl.transforms.real_camera import CameraPipeline, HoleFilling

__all__ = ["ChunkMode", "PolicyRunner", "policy_layout"]

logger = logging.getLogger(__name__)

_LAYOUT_FIELDS = (
    "n_obs_steps",
    "horizon",
    "n_action_steps",
    "image_size",
    "num_points",
    "proprio_dim",
    "action_dim",
)


def policy_layout(policy) -> dict[str, int]:
    """The data layout of a policy that the runner needs (timing, sizes, dimensions).

    The one place the runner reads it: each field from ``policy.config`` when the policy
    has one holding it, otherwise from the policy's attribute of that name.

    Examples:
        >>> from dipole_trl import make_policy
        >>> policy_layout(make_policy("pc_dp3", action_dim=2, proprio_dim=3, image_size=32,
        ...                           num_points=64, down_dims=(16, 32, 64)))  # doctest: +NORMALIZE_WHITESPACE
        {'n_obs_steps': 3, 'horizon': 8, 'n_action_steps': 4, 'image_size': 32,
         'num_points': 64, 'proprio_dim': 3, 'action_dim': 2}
    """
    config = getattr(policy, "config", None)
    out = {}
    for name in _LAYOUT_FIELDS:
        value = getattr(config, name, None) if config is not None else None
        out[name] = int(getattr(policy, name) if value is None else value)
    return out


class PolicyRunner:
    """Feeds a policy one raw observation at a time and returns one action per control tick.

    Args:
        policy: a :class:`~dipole_trl.policy.DiffusionPolicy` (its normalizers set, as
            in a checkpoint); put in eval mode.

    Keyword Args:
        mode: ``"plain"``, ``"ensemble"`` or ``"async"`` (module docstring).
        camera: the :class:`~dipole_trl.transforms.CameraPipeline` turning frames into
            the image and the point cloud; default: one built from the policy's
            ``image_size`` / ``num_points`` with ``workspace``, ``convention``, ``seed``.
        workspace: world-frame crop box of the points (the training data's).
        convention: ``"opengl"`` (the benchmark's cameras) or ``"opencv"`` extrinsics.
        hole_filling, distortion: depth hole filling and lens coefficients of the default
            camera (:class:`~dipole_trl.transforms.CameraPipeline`).
        seed: seeds the farthest-point-sampling generator of the default camera.
        ensemble_decay: ``m`` of ACT's weights ``exp(-m * i)`` (``"ensemble"``; ACT: 0.01).
        replan_margin: ``"async"``: the next chunk is launched when this many actions of
            the current one are left, ``1 .. min(Ta - 1, T - To - 1)`` (default
            ``max(1, min(Ta - 1, T - To - Ta))``: the earliest launch that still leaves a
            whole chunk of ``Ta`` actions after the switch). The inference then has
            ``replan_margin`` control periods to finish.
        control_period_s: the control period; calls slower than it are counted as overruns.
        device: where the policy runs.

    Observations (a dict or an env TensorDict; plain names or ``("observation", name)``)::

        "rgb"          uint8  [3, H, W] or [H, W, 3]          (policies reading RGB)
        "depth"        float  [H, W] or [V, H, W] metres       (policies reading points or
                                                                the depth image;
        "intrinsics"   float  [3, 3] or [V, 3, 3]               V cameras are fused)
        "extrinsics"   float  [4, 4] or [V, 4, 4] camera-to-world
        "point_cloud"  float  [N, 3]   instead of depth + cameras, if computed upstream
        "proprio"      float  [Dp]

    Examples:
        >>> import torch
        >>> from dipole_trl import make_policy
        >>> policy = make_policy("pc_dp3", action_dim=2, proprio_dim=3, image_size=32,
        ...                      num_points=32, down_dims=(16, 32, 64), num_inference_steps=2)
        >>> runner = PolicyRunner(policy, seed=0)
        >>> K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 15.5], [0, 0, 1]])
        >>> E = torch.eye(4); E[2, 3] = 1.0
        >>> obs = {"depth": torch.ones(32, 32), "intrinsics": K, "extrinsics": E,
        ...        "proprio": torch.zeros(3)}
        >>> [runner.act(obs).shape for _ in range(5)][-1], runner.latency()["inference_calls"]
        (torch.Size([2]), 2)
    """

    def __init__(
        self,
        policy,
        *,
        mode: ChunkMode = "plain",
        camera: CameraPipeline | None = None,
        workspace: Workspace | None = None,
        convention: CameraConvention = "opengl",
        hole_filling: HoleFilling = "none",
        distortion=None,
        seed: int | None = 42,
        ensemble_decay: float = 0.01,
        replan_margin: int | None = None,
        control_period_s: float | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        if mode not in CHUNK_MODES:
            raise ValueError(f"mode: got {mode!r}, expected one of {CHUNK_MODES}")
        if getattr(policy, "uses_point_color", False):
            raise NotImplementedError(
                "PolicyRunner: point colours (dipole_early_fusion) are not built by the runner"
            )
        self.device = torch.device(device)
        self.policy = policy.to(self.device).eval()
        layout = policy_layout(policy)
        self.n_obs_steps = layout["n_obs_steps"]
        self.horizon = layout["horizon"]
        self.n_action_steps = layout["n_action_steps"]
        self.image_size = layout["image_size"]
        self.num_points = layout["num_points"]
        self.proprio_dim = layout["proprio_dim"]
        self.action_dim = layout["action_dim"]
        encoder = policy.obs_encoder
        self.uses_rgb, self.uses_points = bool(encoder.uses_rgb), bool(encoder.uses_points)
        self.uses_depth = bool(getattr(encoder, "uses_depth", False))  # the RGB-D baselines
        config = getattr(policy, "config", None)
        self._keys = {  # where the policy reads each entry (its config's keys when it has one)
            name: getattr(config, f"{name}_key", default)
            for name, default in (
                ("rgb", RGB_KEY),
                ("point_cloud", POINT_CLOUD_KEY),
                ("depth", DEPTH_KEY),
                ("proprio", PROPRIO_KEY),
            )
        }
        self.mode = mode
        self.camera = camera or CameraPipeline(
            self.image_size,
            self.num_points,
            workspace=workspace,
            convention=convention,
            hole_filling=hole_filling,
            distortion=distortion,
            seed=seed,
        )
        self.ensemble_decay = float(ensemble_decay)
        # the parts of a frame the policy reads, each at its key: (key, frame entry)
        self._parts = [(self._keys["proprio"], "proprio")] + [
            (self._keys[key], name)
            for key, name, used in (
                ("rgb", "rgb", self.uses_rgb),
                ("point_cloud", "points", self.uses_points),
                ("depth", "depth", self.uses_depth),
            )
            if used
        ]
        keys = [key for key, _ in self._parts]
        #: the history and the chunk transitions, shared with the simulation evaluation
        self.executor = EpisodeExecutor(
            self.policy,
            n_obs_steps=self.n_obs_steps,
            n_action_steps=self.n_action_steps,
            horizon=self.horizon,
            batch_size=1,
            mode=mode,
            in_keys=keys,
            history_keys=keys,
            ensemble_decay=ensemble_decay,
            replan_margin=replan_margin,
            background=True,
            refuse_non_finite=True,  # never sent to a robot (NaN weights, a diverged run)
        )
        self.replan_margin = self.executor.replan_margin or default_replan_margin(
            self.n_obs_steps, self.horizon, self.n_action_steps
        )
        self.control_period_s = control_period_s
        self._lock = threading.Lock()
        self._calls: list[float] = []
        #: the raw observations checked and turned into the policy's entries
        self.observations = ObservationReader(
            self.camera,
            image_size=self.image_size,
            num_points=self.num_points,
            proprio_dim=self.proprio_dim,
            uses_rgb=self.uses_rgb,
            uses_points=self.uses_points,
            uses_depth=self.uses_depth,
        )
        self.reset()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_checkpoint(
        cls,
        path: str | os.PathLike,
        *,
        device: str | torch.device = "cpu",
        ema: bool = True,
        workspace: Workspace | None | Literal["auto"] = "auto",
        convention: CameraConvention | Literal["auto"] = "auto",
        **kwargs: Any,
    ) -> PolicyRunner:
        """A runner for a training checkpoint (EMA weights by default).

        ``workspace`` and ``convention`` default (``"auto"``) to the training data's: the
        camera the training job records in the checkpoint (``extra["camera"]``: the
        dataset's workspace, convention and an importer's ``hole_filling`` and
        ``distortion``), else the dataset's ``metadata.json`` named by the checkpoint
        (``extra["dataset"]``) when it is still there, else the benchmark task of the
        checkpoint's config. Other keyword arguments go to the constructor.

        Raises:
            dipole_trl.checkpoint.CheckpointError: a missing or corrupt checkpoint.
        """
        from dipole_trl.checkpoint import load_checkpoint, load_policy

        state = load_checkpoint(path)
        policy = load_policy(path, ema=ema)
        info = training_camera(state)
        if workspace == "auto":
            workspace = info.get("workspace")
            if workspace is None and policy.obs_encoder.uses_points:
                logger.warning("%s: no workspace known; points are not cropped", path)
        if convention == "auto":
            convention = info.get("convention") or "opengl"
        for name in ("hole_filling", "distortion"):  # an imported dataset's camera options
            if info.get(name) is not None:
                kwargs.setdefault(name, info[name])
        return cls(policy, workspace=workspace, convention=convention, device=device, **kwargs)

    # ------------------------------------------------------------------ episode state
    def reset(self) -> None:
        """Starts a new episode: clears the history and the chunks (keeps the point sampler's
        stream, as the evaluation env does across episodes)."""
        self.executor.reset()
        self._step = 0

    def close(self) -> None:
        """Stops the background thread (``"async"``)."""
        self.executor.close()

    def __enter__(self) -> PolicyRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def empty_frames(self) -> int:
        """Depth frames without a valid pixel so far (camera dropouts; warned once each)."""
        return self.observations.empty_frames

    def warmup(self) -> float:
        """One inference on an all-zero history, before the control loop starts.

        The first inference of a process pays for lazy allocations (a few times the
        steady latency); a robot should not wait for it mid-motion. It changes nothing of
        the runner's state and draws the same random numbers as any inference (as the
        probe call with which a TorchRL collector starts). Returns its seconds.
        """
        to, size = self.n_obs_steps, self.image_size
        entries: dict = {self._keys["proprio"]: torch.zeros(1, to, self.proprio_dim)}
        if self.uses_rgb:
            entries[self._keys["rgb"]] = torch.zeros(1, to, 3, size, size, dtype=torch.uint8)
        if self.uses_depth:
            entries[self._keys["depth"]] = torch.ones(1, to, size, size)
        if self.uses_points:
            entries[self._keys["point_cloud"]] = torch.zeros(1, to, self.num_points, 3)
        start = time.perf_counter()
        self.policy(TensorDict(entries, [1]).to(self.device))
        return time.perf_counter() - start

    # ------------------------------------------------------------------ acting
    def act(self, observation: Mapping) -> torch.Tensor:
        """The action for this control tick, float32 ``[Da]`` (on the CPU).

        Raises:
            KeyError / ValueError: the observation lacks a key the checkpoint needs, an
                entry has another shape or dtype than the checkpoint's, or the
                proprioception (or a given point cloud) is not finite (named).
            FloatingPointError: the policy's action is not finite (never returned).

        A depth frame without any valid pixel (a camera dropout) is not refused: it warns
        once per dropout and counts in :attr:`empty_frames`.
        """
        start = time.perf_counter()
        frame = self.observations(observation, self._step)
        td = TensorDict({key: frame[name][None] for key, name in self._parts}, [1])
        action = self.executor.act(td)[0].to(torch.float32)
        self._step += 1
        with self._lock:
            self._calls.append(time.perf_counter() - start)
        return action

    # ------------------------------------------------------------------ report
    def latency(self) -> dict[str, Any]:
        """Wall time of the :meth:`act` calls and of the inferences so far, in milliseconds.

        Returns:
            ``{"mode", "calls", "mean_ms", "p50_ms", "p95_ms", "max_ms",
            "inference_calls", "inference_mean_ms", "stalls", "overruns"}`` (``overruns``:
            calls slower than ``control_period_s``, ``None`` without one).
        """
        with self._lock:
            calls = np.asarray(self._calls) * 1e3
        inference = np.asarray(list(self.executor.inference_seconds)) * 1e3

        def q(x, p):
            return round(float(np.percentile(x, p)), 3) if x.size else math.nan

        return {
            "mode": self.mode,
            "calls": int(calls.size),
            "mean_ms": round(float(calls.mean()), 3) if calls.size else math.nan,
            "p50_ms": q(calls, 50),
            "p95_ms": q(calls, 95),
            "max_ms": round(float(calls.max()), 3) if calls.size else math.nan,
            "inference_calls": int(inference.size),
            "inference_mean_ms": round(float(inference.mean()), 3) if inference.size else math.nan,
            "stalls": self.executor.stalls,
            "overruns": None
            if self.control_period_s is None
            else int((calls > self.control_period_s * 1e3).sum()),
        }

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(mode={self.mode!r}, n_obs_steps={self.n_obs_steps}, "
            f"horizon={self.horizon}, n_action_steps={self.n_action_steps}, "
            f"image_size={self.image_size}, num_points={self.num_points})"
        )
