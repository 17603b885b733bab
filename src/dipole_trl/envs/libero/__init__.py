"""LIBERO as a third suite: ``make_env("libero/<suite>/<task>", level, split, ...)``.

Any task of any suite the installed LIBERO registers (``"libero/libero_object/0"``,
``"libero/libero_object/pick_up_the_butter_and_place_it_in_the_basket"``), and the
paper's four LIBERO-Object pick tasks by short names: ``"libero/alphabet_soup"``,
``"libero/tomato_sauce"``, ``"libero/butter"``, ``"libero/orange_juice"``. They run
through the same adapters, observation keys, demonstration generator and evaluation as
the tabletop and MetaWorld tasks. Needs the ``libero`` extra
(``pip install -e ".[libero]"``); without it, asking for a LIBERO task raises an
``ImportError`` naming the extra.

* :class:`~dipole_trl.envs.libero.sim.LiberoSim` -- the simulator core;
* :mod:`~dipole_trl.envs.libero.tasks` -- the task names and their classes;
* :mod:`~dipole_trl.envs.libero.levels` -- L0-L2 and their IID / OOD pools;
* :mod:`~dipole_trl.envs.libero.expert` -- the scripted pick-and-place expert;
* :mod:`~dipole_trl.envs.libero.compat` -- the import gate.

``docs/libero.md`` has the protocol, the design choices and the expert table.
"""

from dipole_trl.envs.libero.compat import INSTALL_HINT, require_libero
from dipole_trl.envs.libero.sim import LiberoSim
from dipole_trl.envs.libero.tasks import (
    LIBERO_PREFIX,
    PAPER_TASKS,
    libero_task_class,
    libero_task_names,
)

__all__ = [
    "INSTALL_HINT",
    "LIBERO_PREFIX",
    "PAPER_TASKS",
    "LiberoSim",
    "libero_task_class",
    "libero_task_names",
    "require_libero",
]
