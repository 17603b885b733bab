"""dipole_trl: DIPOLE (diffusion policy with complementarity encoders) for TorchRL.

The names below load on first use (PEP 562), so that the torch-free configuration layer
(:mod:`dipole_trl.configs`) imports without torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# MUJOCO_GL=egl (and a rank's EGL device) before anything below imports MuJoCo
from dipole_trl.headless import configure_rendering

configure_rendering()

#: public name -> the module that defines it
_EXPORTS = {
    "DiffusionLoss": "dipole_trl.objectives",
    "DiffusionPolicy": "dipole_trl.policy",
    "EMA": "dipole_trl.optim",
    "MODEL_NAMES": "dipole_trl.configs.policy",
    "PolicyConfig": "dipole_trl.configs.policy",
    "keys": "dipole_trl.keys",
    "make_lr_scheduler": "dipole_trl.optim",
    "make_optimizer": "dipole_trl.optim",
    "make_policy": "dipole_trl.policy",
}
__all__ = sorted(_EXPORTS)
__version__ = "0.1.0"

if TYPE_CHECKING:
    from dipole_trl import keys
    from dipole_trl.configs.policy import MODEL_NAMES, PolicyConfig
    from dipole_trl.objectives import DiffusionLoss
    from dipole_trl.optim import EMA, make_lr_scheduler, make_optimizer
    from dipole_trl.policy import DiffusionPolicy, make_policy


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'dipole_trl' has no attribute {name!r}")
    module = importlib.import_module(_EXPORTS[name])
    value = module if name == "keys" else getattr(module, name)
    globals()[name] = value
    return value
