"""Headless rendering defaults, set when ``dipole_trl`` is imported, before MuJoCo is.

MuJoCo reads ``MUJOCO_GL`` once, when it is imported; unset, it tries GLFW, which needs a
display and fails on a server. :func:`configure_rendering` sets ``MUJOCO_GL=egl`` (GPU EGL
on a GPU machine, Mesa's software EGL on a CPU one) unless the user chose a backend, and,
when several local DDP ranks share a machine with several GPUs, ``MUJOCO_EGL_DEVICE_ID`` to
the rank's local index (MuJoCo maps it to the CUDA device of that index), so that each
rank renders on its own GPU. A variable already set is never changed. ``import torchrl``
(or ``mujoco``) before ``import dipole_trl`` loads MuJoCo first: set ``MUJOCO_GL``
yourself then.

This module imports nothing but the standard library and, when DDP variables are set,
torch (for the GPU count).
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

__all__ = ["configure_rendering"]


def configure_rendering(
    environ: MutableMapping[str, str] | None = None, *, cuda_devices: int | None = None
) -> dict[str, str]:
    """Sets the rendering defaults in ``environ`` (``os.environ``); returns those it set.

    Keyword Args:
        cuda_devices: the GPU count (default ``torch.cuda.device_count()``, read only when
            ``LOCAL_RANK`` and ``LOCAL_WORLD_SIZE > 1`` are set).

    Examples:
        >>> env = {"LOCAL_RANK": "1", "LOCAL_WORLD_SIZE": "2"}
        >>> configure_rendering(env, cuda_devices=2)
        {'MUJOCO_GL': 'egl', 'MUJOCO_EGL_DEVICE_ID': '1'}
        >>> configure_rendering({"MUJOCO_GL": "osmesa"}, cuda_devices=0)
        {}
    """
    environ = os.environ if environ is None else environ
    chosen: dict[str, str] = {}
    if not environ.get("MUJOCO_GL"):
        chosen["MUJOCO_GL"] = "egl"
    backend = chosen.get("MUJOCO_GL", environ.get("MUJOCO_GL", "")).lower()
    ranks = int(environ.get("LOCAL_WORLD_SIZE", "1") or 1)
    if backend == "egl" and "LOCAL_RANK" in environ and ranks > 1:
        if "MUJOCO_EGL_DEVICE_ID" not in environ:
            if cuda_devices is None:
                import torch

                cuda_devices = torch.cuda.device_count()
            if cuda_devices > 1:  # one GPU or none: every rank uses the default device
                local_rank = int(environ["LOCAL_RANK"])
                chosen["MUJOCO_EGL_DEVICE_ID"] = str(local_rank % cuda_devices)
    environ.update(chosen)
    return chosen
