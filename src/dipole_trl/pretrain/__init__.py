"""In-domain encoder pretraining for the baselines the paper uses pretrained.

- :mod:`dipole_trl.pretrain.multimae`: MultiMAE's masked cross-modal reconstruction on a
  demonstration dataset's RGB-D frames (``python -m dipole_trl.pretrain.multimae``), for
  ``rgbd_multimae``.
- :mod:`dipole_trl.pretrain.ponderv2`: PonderV2's rendering objective (the SpUNet's voxel
  features rendered into the frame's colour and depth) on a demonstration dataset
  (``python -m dipole_trl.pretrain.ponderv2``), for ``pc_ponderv2``.

:func:`load_pretrained_encoder` reads either checkpoint (by its ``format``) into the
matching encoder of a policy; the recipe's ``--pretrained`` calls it.

(The submodules are imported on use, so ``python -m dipole_trl.pretrain.<name>`` runs each
once, and the PonderV2 path alone needs the ``ponderv2`` extra.)
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

__all__ = [
    "ENCODER_FORMATS",
    "check_encoder_checkpoint",
    "find_encoder",
    "load_pretrained_encoder",
    "read_encoder_checkpoint",
]

#: checkpoint ``format`` -> the module that writes and loads it
ENCODER_FORMATS = {
    "dipole_trl.multimae_encoder": "dipole_trl.pretrain.multimae",
    "dipole_trl.ponderv2_encoder": "dipole_trl.pretrain.ponderv2",
}


def find_encoder(target: nn.Module, cls: type, kind: str, model: str) -> nn.Module:
    """The one ``cls`` encoder in ``target`` (or ``target`` itself).

    Raises:
        TypeError: ``target`` holds none or several (the message names ``kind`` and the
            ``make_policy`` name ``model`` that has one).
    """
    if isinstance(target, cls):
        return target
    found = [m for m in target.modules() if isinstance(m, cls)]
    if len(found) != 1:
        raise TypeError(
            f"load_pretrained_encoder: {type(target).__name__} holds {len(found)} {kind} "
            f"encoders, expected exactly one (build the policy with make_policy('{model}', ...))"
        )
    return found[0]


def read_encoder_checkpoint(
    path: str | os.PathLike, formats: tuple[str, ...], version: int | None = None
) -> dict:
    """Reads an encoder checkpoint (``weights_only``) and checks its ``format`` / ``version``.

    Raises:
        FileNotFoundError: no such file; ValueError: unreadable, or another format or
            version (the message names what was found and what was expected).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"encoder checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise ValueError(f"{path}: not a readable torch checkpoint ({err})") from err
    return check_encoder_checkpoint(state, path, formats, version)


def check_encoder_checkpoint(
    state: object, path: str | os.PathLike, formats: tuple[str, ...], version: int | None = None
) -> dict:
    """Checks the ``format`` / ``version`` of a checkpoint read from ``path``; returns it.

    Raises:
        ValueError: another format or version (the message names what was found and what
            was expected).
    """
    fmt = state.get("format") if isinstance(state, dict) else type(state).__name__
    if fmt not in formats:
        expected = repr(formats[0]) if len(formats) == 1 else f"one of {sorted(formats)}"
        raise ValueError(f"{path}: format is {fmt!r}, expected {expected}")
    if version is not None and state.get("version") != version:
        raise ValueError(f"{path}: version is {state.get('version')!r}, expected {version}")
    return state


def load_pretrained_encoder(target: nn.Module, path: str | os.PathLike) -> nn.Module:
    """Loads a MultiMAE or PonderV2 encoder checkpoint into ``target``, by its ``format``.

    Returns:
        the encoder loaded (its ``pretrained_from`` is ``str(path)``).

    Raises:
        FileNotFoundError: no such file; ValueError: not one of :data:`ENCODER_FORMATS`
            (the message names the format found and the valid ones), or the checkpoint
            does not fit the target; TypeError: ``target`` has no encoder of that kind.
    """
    import importlib

    state = read_encoder_checkpoint(path, tuple(ENCODER_FORMATS))
    module = importlib.import_module(ENCODER_FORMATS[state["format"]])
    return module.load_pretrained_encoder(target, path, state=state)
