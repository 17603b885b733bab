"""MetaWorld as a second suite: ``make_env("metaworld/<name>", level, split, ...)``.

The 50 MetaWorld v3 tasks (``"metaworld/box-close"``, ``"metaworld/assembly"``, ...) run
through the same adapters, observation keys, demonstration generator and evaluation as
the tabletop tasks. Needs the ``metaworld`` extra (``pip install -e ".[metaworld]"``);
without it, asking for a MetaWorld task raises an ``ImportError`` naming the extra.

* :class:`~dipole_trl.envs.metaworld.sim.MetaWorldSim` -- the simulator core;
* :mod:`~dipole_trl.envs.metaworld.levels` -- L0-L2 and their IID / OOD pools;
* :mod:`~dipole_trl.envs.metaworld.compat` -- the import gate and the weld fix.

``docs/metaworld.md`` has the design choices, the dependency note and the expert table.
"""

from dipole_trl.envs.metaworld.compat import INSTALL_HINT, require_metaworld
from dipole_trl.envs.metaworld.sim import MetaWorldSim, metaworld_task_class, metaworld_task_names

__all__ = [
    "INSTALL_HINT",
    "MetaWorldSim",
    "metaworld_task_class",
    "metaworld_task_names",
    "require_metaworld",
]
