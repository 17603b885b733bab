"""dipole_trl: DIPOLE (diffusion policy with complementarity encoders) for TorchRL."""

# MUJOCO_GL=egl (and a rank's EGL device) before anything below imports MuJoCo
from dipole_trl.headless import configure_rendering

configure_rendering()

from dipole_trl import keys  # noqa: E402
from dipole_trl.config import PolicyConfig  # noqa: E402
from dipole_trl.objectives import DiffusionLoss  # noqa: E402
from dipole_trl.policy import POLICY_NAMES, DiffusionPolicy, make_policy  # noqa: E402
from dipole_trl.training import EMA, make_lr_scheduler, make_optimizer  # noqa: E402

__all__ = [
    "DiffusionLoss",
    "DiffusionPolicy",
    "EMA",
    "POLICY_NAMES",
    "PolicyConfig",
    "keys",
    "make_lr_scheduler",
    "make_optimizer",
    "make_policy",
]
__version__ = "0.1.0"
