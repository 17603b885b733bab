"""Receptacles of the pick-and-place tasks: the training basket and three unseen ones.

Each receptacle is a joint-less body named ``"receptacle"`` (moved per episode through
``body_pos`` / ``body_quat``) built from boxes, plus what the task and its expert need
to know about it: where to release an object (``drop``, receptacle frame), its rim
height, its footprint radius (for collision-free layouts) and an ``inside`` test.

The zero-shot variants mirror the paper's Table 5 (a plate replaced by a drawer, a bowl
or a yogurt cup): ``bowl`` (round, low), ``cup`` (round, narrow, tall) and ``drawer``
(a deep box whose back half is covered, so it only opens towards the front).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dipole_trl.envs.mjcf import fmt

__all__ = ["Receptacle", "RECEPTACLES", "receptacle_xml"]


@dataclass(frozen=True)
class Receptacle:
    """Geometry of a receptacle (metres, receptacle frame: origin on the table, z up).

    Attributes:
        kind: ``"basket"``, ``"bowl"``, ``"cup"`` or ``"drawer"``.
        half: inner half-width (box) or inner radius (round).
        height: rim height above the table.
        round: round (test by radius) or square (test by |x|, |y|).
        drop: where the expert releases an object, ``(x, y)``.
        radius: footprint radius for layouts.
        colour: RGB.
    """

    kind: str
    half: float
    height: float
    round: bool
    drop: tuple[float, float]
    radius: float
    colour: tuple[float, float, float]

    def inside(self, p: np.ndarray, half_height: float = 0.0) -> bool:
        """Whether an object centred at ``p`` (receptacle frame) sits inside: its centre
        within the walls, its bottom (``z - half_height``) in the lower half of the rim."""
        x, y, z = p
        within = math.hypot(x, y) < self.half if self.round else max(abs(x), abs(y)) < self.half
        if self.kind == "drawer":
            within = within and y < self.half * 0.9
        return bool(within and z - half_height < self.height / 2)


WALL = 0.008
RECEPTACLES = {
    "basket": Receptacle("basket", 0.08, 0.06, False, (0.0, 0.0), 0.125, (0.55, 0.38, 0.2)),
    "bowl": Receptacle("bowl", 0.085, 0.045, True, (0.0, 0.0), 0.1, (0.85, 0.85, 0.8)),
    "cup": Receptacle("cup", 0.058, 0.085, True, (0.0, 0.0), 0.075, (0.9, 0.9, 0.95)),
    "drawer": Receptacle("drawer", 0.09, 0.085, False, (0.0, -0.045), 0.135, (0.6, 0.75, 0.85)),
}


def receptacle_xml(kind: str) -> str:
    """The ``"receptacle"`` body of ``kind`` (geoms ``receptacle_*``)."""
    r = RECEPTACLES[kind]
    rgba = fmt((*r.colour, 1.0))
    geoms = [
        f'<geom name="receptacle_bottom" type="box" pos="0 0 0.003" size="{fmt((r.half + WALL, r.half + WALL, 0.003))}" rgba="{rgba}"/>'
    ]
    if r.round:
        n = 16
        seg = r.half * math.tan(math.pi / n) + WALL  # half length of one wall segment
        for i in range(n):
            a = 2 * math.pi * i / n
            c, s = math.cos(a), math.sin(a)
            pos = ((r.half + WALL / 2) * c, (r.half + WALL / 2) * s, r.height / 2)
            geoms.append(
                f'<geom name="receptacle_wall{i}" type="box" pos="{fmt(pos)}" '
                f'size="{fmt((WALL / 2, seg, r.height / 2))}" euler="0 0 {fmt(a)}" rgba="{rgba}"/>'
            )
    else:
        h, o = r.half, r.half + WALL / 2
        for name, pos, size in (
            ("front", (0, -o, r.height / 2), (h + WALL, WALL / 2, r.height / 2)),
            ("back", (0, o, r.height / 2), (h + WALL, WALL / 2, r.height / 2)),
            ("left", (-o, 0, r.height / 2), (WALL / 2, h, r.height / 2)),
            ("right", (o, 0, r.height / 2), (WALL / 2, h, r.height / 2)),
        ):
            geoms.append(
                f'<geom name="receptacle_{name}" type="box" pos="{fmt(pos)}" size="{fmt(size)}" rgba="{rgba}"/>'
            )
        if kind == "drawer":  # the back half is covered: it opens only towards the front
            geoms.append(
                f'<geom name="receptacle_cover" type="box" pos="{fmt((0, h / 2 + WALL / 2, r.height - 0.004))}" '
                f'size="{fmt((h + WALL, h / 2 + WALL / 2, 0.004))}" rgba="{rgba}"/>'
            )
    return f'<body name="receptacle" pos="0 0 1">{"".join(geoms)}</body>'
