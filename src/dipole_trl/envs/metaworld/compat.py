"""The ``metaworld`` package, imported once, with the one fix it needs on today's MuJoCo.

``metaworld`` is an optional dependency: ``pip install -e ".[metaworld]"`` installs
``metaworld==3.0.0``, the newest release that allows the project's ``mujoco`` (3.1.1 pins
``mujoco==3.3.0``; see ``docs/metaworld.md``). On a MuJoCo whose welds hold 12 numbers
(3.17, 4.x: ``eq_data[i]``) where older releases stored 11, both releases fail in
``SawyerMocapBase.reset_mocap_welds``, which writes 11. The first 11 keep their meaning
(anchor, relative pose, torque scale), so :func:`_reset_mocap_welds` writes exactly those;
on an 11-number MuJoCo it does what MetaWorld's own method does.
"""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["INSTALL_HINT", "require_metaworld"]

INSTALL_HINT = (
    "MetaWorld tasks need the 'metaworld' extra: pip install -e '.[metaworld]' "
    "(or pip install 'dipole_trl[metaworld]'), which installs metaworld==3.0.0"
)
# MetaWorld's weld: anchor 0, relative position 0, relative quaternion (-1, 0, 0, 0), torque scale 5.
_WELD = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0])
_patched = False


def _reset_mocap_welds(self) -> None:
    """MetaWorld's ``reset_mocap_welds`` writing the 11 fields every MuJoCo release has."""
    if self.model.nmocap > 0 and self.model.eq_data is not None:
        for i in range(self.model.eq_data.shape[0]):
            if self.model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                self.model.eq_data[i, : len(_WELD)] = _WELD


def require_metaworld():
    """Imports ``metaworld`` (patched for 12-number welds) or raises an ``ImportError`` naming the extra."""
    global _patched
    try:
        import metaworld
        import metaworld.policies
        import metaworld.sawyer_xyz_env
    except ImportError as err:
        raise ImportError(INSTALL_HINT) from err
    if not _patched:
        metaworld.sawyer_xyz_env.SawyerMocapBase.reset_mocap_welds = _reset_mocap_welds
        _patched = True
    return metaworld
