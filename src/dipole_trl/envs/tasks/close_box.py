"""CloseBox: push the hinged lid of a box shut."""

from __future__ import annotations

import math

import numpy as np

from dipole_trl.envs.experts import Waypoint
from dipole_trl.envs.randomization import CellPool
from dipole_trl.envs.mjcf import SceneBuilder, fmt
from dipole_trl.envs.tabletop import TabletopSim

__all__ = ["CloseBoxEnv"]


class CloseBoxEnv(TabletopSim):
    """Close the lid of a box standing on the table.

    Goal: the lid, hinged along the box's back edge and open past vertical at reset, is
    pushed forward until it lies on the box.

    Observations: RGB-D camera, intrinsics, extrinsics, proprioception (see
    :class:`~dipole_trl.envs.tabletop.TabletopSim`).

    Success: the hinge angle is below ``CLOSED_ANGLE`` (0.12 rad, ~7 degrees).
    The box is placed anywhere in a 40 x 24 cm region with any yaw.
    """

    TASK = "close_box"
    MAX_STEPS = 80
    CLOSED_ANGLE = 0.12
    OPEN_ANGLE = 1.95
    HALF = (0.09, 0.07, 0.08)  # box half-width (x), half-depth (y), height
    WALL = 0.008
    # (x, y, yaw) of the box in the table frame.
    # Any yaw: with +-40 degrees the mean demonstration replayed blind closed the lid in
    # 28-48 % of the L0 episodes; the hinge must face every direction for blind replay to fail.
    PLACEMENT = CellPool(
        "box_pose", low=(-0.2, -0.14, -math.pi), high=(0.2, 0.1, math.pi), bins=(4, 4, 4)
    )
    UNSEEN = ((-0.2, 0.13, -math.pi), (0.2, 0.2, math.pi))

    def _build_task(self, scene: SceneBuilder) -> None:
        hx, hy, h = self.HALF
        w = self.WALL
        walls = [
            ("box_bottom", (0, 0, w / 2), (hx, hy, w / 2)),
            ("box_front", (0, -hy + w / 2, h / 2), (hx, w / 2, h / 2)),
            ("box_back", (0, hy - w / 2, h / 2), (hx, w / 2, h / 2)),
            ("box_left", (-hx + w / 2, 0, h / 2), (w / 2, hy, h / 2)),
            ("box_right", (hx - w / 2, 0, h / 2), (w / 2, hy, h / 2)),
        ]
        geoms = "".join(
            f'<geom name="{n}" type="box" pos="{fmt(p)}" size="{fmt(s)}" rgba="0.2 0.45 0.75 1"/>'
            for n, p, s in walls
        )
        scene.add_body(
            f'<body name="box" pos="0 0 1">{geoms}'
            f'<body name="lid" pos="0 {fmt(hy)} {fmt(h)}">'
            f'<joint name="lid_hinge" type="hinge" axis="-1 0 0" range="0 {fmt(self.OPEN_ANGLE)}" '
            f'damping="0.02"/>'
            f'<geom name="lid" type="box" pos="0 {fmt(-hy)} 0.005" size="{fmt((hx, hy, 0.005))}" '
            f'mass="0.1" rgba="0.85 0.55 0.2 1"/>'
            f'<geom name="lid_handle" type="box" pos="0 {fmt(-2 * hy + 0.01)} 0.015" '
            f'size="0.03 0.008 0.008" mass="0.01" rgba="0.85 0.55 0.2 1"/></body></body>'
        )

    def _object_colours(self):
        return {
            "box": (
                (0.2, 0.45, 0.75),
                ("box_bottom", "box_front", "box_back", "box_left", "box_right"),
            ),
            "lid": ((0.85, 0.55, 0.2), ("lid", "lid_handle")),
        }

    def _place(self, rng: np.random.Generator, region: str) -> None:
        x, y, yaw = self.sample_placement(rng, region)
        self.box_pose = (float(x), float(y), float(yaw))
        self.set_static_body("box", (x, y, 0.0), yaw)
        self.data.qpos[self.model.jnt_qposadr[self.joint_id("lid_hinge")]] = self.OPEN_ANGLE

    def lid_angle(self) -> float:
        return float(self.data.qpos[self.model.jnt_qposadr[self.joint_id("lid_hinge")]])

    def _is_success(self) -> bool:
        return self.lid_angle() < self.CLOSED_ANGLE

    def _expert_plan(self) -> list[Waypoint]:
        x, y, yaw = self.box_pose
        c, s = math.cos(yaw), math.sin(yaw)

        def at(bx, by, bz):  # box frame -> table frame
            return (x + c * bx - s * by, y + s * bx + c * by, bz)

        # Closed fingers push the lid whatever the hand's yaw: the hand keeps the table's
        # yaw, so only the path, not the orientation, depends on how the box is turned.
        return [
            self.waypoint(at(0, 0.21, 0.30), 0.0, 0.0, speed=0.03),
            self.waypoint(at(0, 0.20, 0.16), 0.0, 0.0, speed=0.03),
            self.waypoint(at(0, -0.02, 0.16), 0.0, 0.0, speed=0.015, timeout=40),
            self.waypoint(at(0, -0.04, 0.13), 0.0, 0.0, speed=0.015),
        ]
