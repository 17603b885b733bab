"""Pick-and-place into a receptacle in clutter: soup, butter, juice, tomato (after LIBERO).

Each task names a target (a shape and a colour) among four distractors: two share the
target's shape in other colours, two share its colour in other shapes, so neither
geometry nor appearance alone says which object to take. Shapes (table frame, metres)::

    can      cylinder r 3 cm, 10 cm tall         (alphabet soup)
    bar      box 9 x 4 x 3 cm                     (butter)
    carton   box 5.6 x 5.6 x 11 cm                (orange juice)
    ball     sphere r 3 cm                        (tomato)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dipole_trl.envs.experts import Waypoint
from dipole_trl.envs.randomization import CellPool, Slot
from dipole_trl.envs.receptacles import RECEPTACLES, receptacle_xml
from dipole_trl.envs.mjcf import SceneBuilder, fmt
from dipole_trl.envs.tabletop import TabletopSim

__all__ = [
    "OBJECT_SLOTS",
    "RECEPTACLE_SLOT",
    "object_slots",
    "SHAPES",
    "COLOURS",
    "PickPlaceEnv",
    "PickSoupEnv",
    "PickButterEnv",
    "PickJuiceEnv",
    "PickTomatoEnv",
    "PICK_TASKS",
]


@dataclass(frozen=True)
class Shape:
    """An object shape and how the expert grasps it.

    Attributes:
        geom: MJCF geom attributes (type and size).
        height: object height.
        radius: footprint radius (layouts).
        grasp_z: fingertip height above the object's bottom at the grasp.
        opening: finger target while approaching.
        period: yaw symmetry of the grasp (0: any yaw).
        grasp_offset: hand yaw relative to the object's yaw.
        mass: kilograms.
    """

    geom: str
    height: float
    radius: float
    grasp_z: float
    opening: float
    period: float
    grasp_offset: float = 0.0
    mass: float = 0.1


SHAPES = {
    "can": Shape('type="cylinder" size="0.03 0.05"', 0.10, 0.03, 0.03, 0.045, 0.0, mass=0.15),
    "bar": Shape(
        'type="box" size="0.045 0.02 0.015"',
        0.03,
        0.05,
        0.006,
        0.035,
        math.pi,
        math.pi / 2,
        mass=0.08,
    ),
    "carton": Shape(
        'type="box" size="0.028 0.028 0.055"', 0.11, 0.04, 0.035, 0.045, math.pi / 2, mass=0.15
    ),
    "ball": Shape('type="sphere" size="0.03"', 0.06, 0.03, 0.012, 0.045, 0.0, mass=0.08),
}
COLOURS = {
    "red": (0.82, 0.1, 0.08),
    "yellow": (0.95, 0.82, 0.15),
    "orange": (0.98, 0.5, 0.05),
    "green": (0.15, 0.62, 0.2),
    "blue": (0.15, 0.32, 0.85),
    "purple": (0.52, 0.2, 0.7),
}


# The layout of benchmark version 4 (table frame, metres; +x right and +y away from the
# camera): every object in its own small init region, as LIBERO's scene files place them
# (its regions are ~5 x 5 cm, the basket's 2 x 2 cm, with a fixed yaw). The target's slot
# comes first, then the distractors' in the order of ``objects()``: two beside the target
# in the front row, two beside the basket at the back. Each object is drawn within
# +-5 cm of its slot's centre with a yaw within +-15 degrees, the basket within +-1 cm
# with a fixed yaw; a wrong object is always 16 cm or less from a plausible grasp. The
# size was chosen by measurement: blind replay of the mean demonstration succeeds on
# 2.5 cm slots 78 % of the time and on 5 cm slots at most 30 % (docs/benchmark.md). OOD
# draws the target and the basket from the 4 cm band just outside their slots (the front
# row's towards the camera, the back's away from it); the distractors stay in their slots.
SLOT_HALF, SLOT_YAW = 0.05, math.radians(15.0)


def object_slots(half: float = SLOT_HALF, yaw: float = SLOT_YAW) -> tuple[Slot, ...]:
    """The five object slots of version 4, each ``+- half`` metres and ``+- yaw`` radians."""
    centres = ((-0.16, -0.10), (0.0, -0.14), (0.16, -0.10), (-0.25, 0.10), (0.25, 0.10))
    sides = ("-y", "-y", "-y", "+y", "+y")
    return tuple(Slot(c, half, yaw, side=s) for c, s in zip(centres, sides, strict=True))


OBJECT_SLOTS: tuple[Slot, ...] = object_slots()
RECEPTACLE_SLOT = Slot((0.0, 0.12), 0.01, 0.0, side="+y")


class PickPlaceEnv(TabletopSim):
    """Pick the target object out of clutter and put it into the receptacle.

    Goal: grasp the object of ``TARGET`` (shape, colour), carry it over the receptacle
    (a basket; a bowl, a cup or a drawer-like box in the zero-shot variants) and drop it.

    Observations: RGB-D camera, intrinsics, extrinsics, proprioception (see
    :class:`~dipole_trl.envs.tabletop.TabletopSim`).

    Success: the target's centre is within the receptacle's walls, its bottom below half
    the rim height, and no finger touches it.

    Layout (benchmark version 4): each object in its own slot (``OBJECT_SLOTS``,
    ``RECEPTACLE_SLOT``), as LIBERO lays out its original tasks; OOD moves the target and
    the receptacle into the band beside their slots. Two layout variants: ``shuffled``
    permutes the objects among the slots every episode (same regions and splits: only
    appearance says which slot holds the target), and ``scatter`` places them anywhere in
    a 56 x 44 cm region with any yaw (version 3's layout, a zero-shot spatial stress as the
    paper's FetchBottle evaluation over the whole workspace).
    """

    MAX_STEPS = 160
    # Benchmark version 3: the home is jittered. With one fixed home the hand's position
    # after the first step says which object is the target
    # (results/tabletop/v3/pick_soup_L1/notes.md), so only the first window taught the policies to find it in the scene.
    # 4: the objects in slots (module constants OBJECT_SLOTS, RECEPTACLE_SLOT); version
    # 3's scatter is the ``scatter`` variant. 5: the table turns under the slots at L1+
    # (envs/tabletop.py); L0 is version 4's.
    BENCHMARK_VERSION = 5
    LEVEL_SINCE = {"L0": 4}
    HOME_JITTER = (0.15, 0.08, 0.05)
    TARGET: tuple[str, str] = ("can", "red")
    SAME_SHAPE_COLOURS: tuple[str, str] = ("blue", "green")
    SAME_COLOUR_SHAPES: tuple[str, str] = ("carton", "bar")
    RECEPTACLE_VARIANTS = ("bowl", "cup", "drawer")
    LAYOUT_VARIANTS = ("scatter", "shuffled")
    OBJECT_SLOTS = OBJECT_SLOTS
    RECEPTACLE_SLOT = RECEPTACLE_SLOT
    GAP = 0.04  # free space between footprints, for the fingers
    # The ``scatter`` variant's pools (version 3's layout).
    PLACEMENT = CellPool(
        "object_pose", low=(-0.28, -0.22, -math.pi), high=(0.28, 0.22, math.pi), bins=(4, 4, 2)
    )
    RECEPTACLE_PLACEMENT = CellPool(
        "receptacle_pose", low=(-0.2, -0.12, -0.5), high=(0.2, 0.14, 0.5), bins=(4, 4, 1)
    )
    UNSEEN = ((-0.28, 0.25, -math.pi), (0.28, 0.3, math.pi))

    # ------------------------------------------------------------------ scene
    def objects(self) -> list[tuple[str, str, str]]:
        """``(body name, shape, colour)`` of the target then the distractors."""
        shape, colour = self.TARGET
        out = [("target", shape, colour)]
        out += [(f"same_shape{i}", shape, c) for i, c in enumerate(self.SAME_SHAPE_COLOURS)]
        out += [(f"same_colour{i}", s, colour) for i, s in enumerate(self.SAME_COLOUR_SHAPES)]
        return out

    @property
    def receptacle(self):
        return RECEPTACLES[self.variant if self.variant in self.RECEPTACLE_VARIANTS else "basket"]

    def _build_task(self, scene: SceneBuilder) -> None:
        scene.add_body(receptacle_xml(self.receptacle.kind))
        for name, shape, colour in self.objects():
            s = SHAPES[shape]
            extra = (
                ' condim="6" friction="1 0.01 0.002"'
                if shape == "ball"
                else ' condim="4" friction="1 0.01 0.001"'
            )
            scene.add_body(
                f'<body name="{name}" pos="0 0 1"><freejoint name="{name}"/>'
                f'<geom name="{name}" {s.geom} mass="{fmt(s.mass)}" rgba="{fmt((*COLOURS[colour], 1))}"{extra}/>'
                "</body>"
            )

    def _object_colours(self):
        out = {name: (COLOURS[colour], (name,)) for name, _, colour in self.objects()}
        geoms = tuple(self.model.geom(i).name for i in range(self.model.ngeom))
        out["receptacle"] = (
            self.receptacle.colour,
            tuple(g for g in geoms if g.startswith("receptacle_")),
        )
        return out

    # ------------------------------------------------------------------ layout
    def slot_order(self, rng: np.random.Generator) -> list[int]:
        """Which slot each object of ``objects()`` takes: the identity, or a permutation
        drawn from ``rng`` in the ``shuffled`` variant."""
        n = len(self.OBJECT_SLOTS)
        return [int(i) for i in rng.permutation(n)] if self.variant == "shuffled" else list(range(n))

    def _draw_layout(self, rng: np.random.Generator, region: str):
        """One draw of the receptacle's and the objects' ``(x, y, yaw)``; ``None`` on overlap."""
        split = "iid" if region == "unseen" else region
        if self.variant == "scatter":
            # The target and the receptacle draw from the region; the distractors always
            # from the training cells: five objects do not fit in the held-out band beside
            # the receptacle, and an OOD trial is about where the target and goal are.
            receptacle = self.RECEPTACLE_PLACEMENT.sample(rng, split)
            draw = [lambda: self.sample_placement(rng, region)]
            draw += [lambda: self.PLACEMENT.sample(rng, "iid")] * (len(self.objects()) - 1)
        else:
            receptacle = self.RECEPTACLE_SLOT.sample(rng, split)
            slots = [self.OBJECT_SLOTS[k] for k in self.slot_order(rng)]
            splits = [split] + ["iid"] * (len(slots) - 1)
            draw = [
                (lambda slot=slot, sp=sp: slot.sample(rng, sp))
                for slot, sp in zip(slots, splits, strict=True)
            ]
            if region == "unseen":
                draw[0] = lambda: self.sample_placement(rng, "unseen")
        placed = [(receptacle[:2], self.receptacle.radius)]
        poses = []
        for (_, shape, _), sample in zip(self.objects(), draw, strict=True):
            r = SHAPES[shape].radius
            for _ in range(100):
                x, y, yaw = sample()
                if all(np.linalg.norm(np.array([x, y]) - p) >= r + q + self.GAP for p, q in placed):
                    break
            else:
                return None
            placed.append((np.array([x, y]), r))
            poses.append((x, y, yaw))
        return receptacle, poses

    def _place(self, rng: np.random.Generator, region: str) -> None:
        for _ in range(200):
            layout = self._draw_layout(rng, region)
            if layout is not None:
                break
        else:
            raise RuntimeError(f"{self.TASK}: no clutter layout found in 200 tries")
        (rx, ry, ryaw), poses = layout
        self.receptacle_pose = (float(rx), float(ry), float(ryaw))
        self.set_static_body("receptacle", (rx, ry, 0.0), ryaw)
        for (name, shape, _), (x, y, yaw) in zip(self.objects(), poses, strict=True):
            self.set_free_body(name, (x, y, SHAPES[shape].height / 2 + 0.0005), yaw)

    def receptacle_frame(self, p_table) -> np.ndarray:
        x, y, yaw = self.receptacle_pose
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = p_table[0] - x, p_table[1] - y
        return np.array([c * dx + s * dy, -s * dx + c * dy, p_table[2]])

    def _is_success(self) -> bool:
        p, _ = self.body_pose_table("target")
        inside = self.receptacle.inside(self.receptacle_frame(p), SHAPES[self.TARGET[0]].height / 2)
        return bool(inside and not self.touching(self._finger_geoms, {self.geom_id("target")}))

    # ------------------------------------------------------------------ expert
    def _grasp_yaw(self, xy: np.ndarray, yaw: float, shape: Shape) -> float:
        """The hand yaw whose finger line stays farthest from the neighbours."""
        if shape.period == 0.0:
            candidates = [k * math.pi / 12 for k in range(12)]
        else:
            base = yaw + shape.grasp_offset
            candidates = [
                base + k * shape.period for k in range(int(round(2 * math.pi / shape.period)))
            ]
        others = [self.body_pose_table(n)[0][:2] for n, _, _ in self.objects()[1:]]
        others.append(np.array(self.receptacle_pose[:2]))

        def clearance(a: float) -> float:
            axis = np.array([math.cos(a), math.sin(a)])
            return min(
                abs(np.dot(o - xy, axis)) - abs(np.cross(axis, o - xy)) * 0.5 for o in others
            )

        best = max(
            candidates, key=lambda a: (round(clearance(a), 2), -abs(math.remainder(a, 2 * math.pi)))
        )
        # turn the least: fingers are symmetric under a half turn
        return math.remainder(best, math.pi)

    def _expert_plan(self) -> list[Waypoint]:
        (tx, ty, tz), tyaw = self.body_pose_table("target")
        shape = SHAPES[self.TARGET[0]]
        yaw = self._grasp_yaw(np.array([tx, ty]), tyaw, shape)
        bottom = tz - shape.height / 2
        grasp_z = bottom + shape.grasp_z
        carry_z = 0.2
        rec = self.receptacle
        rx, ry, ryaw = self.receptacle_pose
        c, s = math.cos(ryaw), math.sin(ryaw)
        dx, dy = rec.drop
        px, py = rx + c * dx - s * dy, ry + s * dx + c * dy
        release_z = rec.height + shape.grasp_z + 0.03
        open_ = shape.opening
        # carry the object with its long side (the hand's y axis) along the receptacle's x
        # axis: a bar fits through the drawer's front opening only that way
        place_yaw = yaw + math.remainder(ryaw + math.pi / 2 - yaw, math.pi)
        return [
            self.waypoint((tx, ty, grasp_z + 0.12), yaw, open_, speed=0.03),
            self.waypoint((tx, ty, grasp_z), yaw, open_, speed=0.02, tol=0.008),
            self.waypoint((tx, ty, grasp_z), yaw, 0.0, hold=5),
            self.waypoint((tx, ty, carry_z), yaw, 0.0, speed=0.025),
            self.waypoint((px, py, carry_z), place_yaw, 0.0, speed=0.025),
            self.waypoint((px, py, release_z), place_yaw, 0.0, speed=0.02, tol=0.01),
            self.waypoint((px, py, release_z), place_yaw, open_, hold=6),
            self.waypoint((px, py, carry_z), place_yaw, open_, speed=0.02),
        ]


class PickSoupEnv(PickPlaceEnv):
    """Put the red soup can into the basket (distractors: blue and green cans, a red carton, a red bar)."""

    TASK = "pick_soup"
    TARGET = ("can", "red")
    SAME_SHAPE_COLOURS = ("blue", "green")
    SAME_COLOUR_SHAPES = ("carton", "bar")


class PickButterEnv(PickPlaceEnv):
    """Put the yellow butter bar into the basket (distractors: blue and red bars, a yellow can, a yellow ball)."""

    TASK = "pick_butter"
    TARGET = ("bar", "yellow")
    SAME_SHAPE_COLOURS = ("blue", "red")
    SAME_COLOUR_SHAPES = ("can", "ball")


class PickJuiceEnv(PickPlaceEnv):
    """Put the orange juice carton into the basket (distractors: green and purple cartons, an orange can, an orange ball)."""

    TASK = "pick_juice"
    TARGET = ("carton", "orange")
    SAME_SHAPE_COLOURS = ("green", "purple")
    SAME_COLOUR_SHAPES = ("can", "ball")


class PickTomatoEnv(PickPlaceEnv):
    """Put the red tomato into the basket (distractors: green and yellow balls, a red can, a red bar)."""

    TASK = "pick_tomato"
    TARGET = ("ball", "red")
    # A ball is grasped at any yaw and low on its side: with 5 cm slots blind replay picked
    # it 42 % of the time (IID, 50 episodes); 6.5 cm slots give 24 %, 8 cm 10 %.
    OBJECT_SLOTS = object_slots(0.065)
    SAME_SHAPE_COLOURS = ("green", "yellow")
    SAME_COLOUR_SHAPES = ("can", "bar")


PICK_TASKS = {cls.TASK: cls for cls in (PickSoupEnv, PickButterEnv, PickJuiceEnv, PickTomatoEnv)}
