"""LIBERO's randomization levels L0-L2 and their IID / OOD pools (the paper's appendix).

The pools follow the tabletop suite's rule (:mod:`dipole_trl.envs.randomization`): a
categorical :class:`~dipole_trl.envs.randomization.Pool` holds out every 4th value, an
ordered one its extremes, a continuous :class:`~dipole_trl.envs.randomization.CellPool`
the band of its last bin along its first axis. What each level draws::

    L0  LIBERO as shipped: every object in its BDDL init region, drawn by LIBERO's own
        sampler (IID); the official init states for the evaluation's IID episodes
        0-49. OOD: the target object outside its region, at 4.5-6.5 cm from the region's
        centre (its 5 x 5 cm square reaches 3.5 cm), wherever that leaves it clear
    L1  L0 + floor and wall texture, tint and specular reflectance, object colour jitter
        within its class (the tabletop's pools), and the position of the whole layout
        (objects and basket together, as if the table moved under a fixed robot and
        camera): an offset of +-4 cm, its +x quarter held out
    L2  L1 + the agentview camera: eye offset, look-at offset and field of view

Examples:
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> bool(LAYOUT_OFFSET.split_of(LAYOUT_OFFSET.sample(rng, "ood")) == "ood")
    True
    >>> OOD_RING
    (0.045, 0.065)
"""

from __future__ import annotations

from dipole_trl.envs.randomization import CellPool, Pool

__all__ = [
    "CAMERA_POOLS",
    "LAYOUT_OFFSET",
    "OOD_RING",
    "SURFACE_MATERIALS",
    "TEXTURE_POOL",
]

#: L0 OOD: distance (metres) of the target object from its init region's centre.
OOD_RING = (0.045, 0.065)
#: L1: planar offset (metres) of the whole layout (objects and basket).
LAYOUT_OFFSET = CellPool("libero_layout", low=(-0.04, -0.04), high=(0.04, 0.04), bins=(4, 4))
#: The scene's surfaces and the material each one's geoms wear (LIBERO's floor scenes).
SURFACE_MATERIALS = {"floor": "floorplane", "wall": "walls_mat"}
#: Textures a surface may wear at L1+ (the scene's own; ``None``: untextured). The
#: held-out value is "untextured".
TEXTURE_POOL = Pool("libero_texture", ("texplane", "tex-wall", "tex-living_room", None))
CAMERA_POOLS = {
    # eye offset in the world x / y plane and height, metres
    "eye_xy": CellPool("libero_eye_xy", low=(-0.08, -0.08), high=(0.08, 0.08), bins=(4, 4)),
    "eye_z": Pool(
        "libero_eye_z", (-0.08, -0.05, -0.03, 0.0, 0.02, 0.04, 0.06, 0.08), hold_out="ends"
    ),
    # offset of the point looked at, metres (x, y)
    "target": CellPool("libero_target", low=(-0.05, -0.05), high=(0.05, 0.05), bins=(4, 4)),
    "fovy": Pool("libero_fovy", (39.0, 41.0, 43.0, 45.0, 47.0, 49.0, 51.0, 53.0), hold_out="ends"),
}
