"""StackCube: put the red cube on the green cube."""

from __future__ import annotations

import math

import numpy as np

from dipole_trl.envs.experts import Waypoint
from dipole_trl.envs.randomization import CellPool
from dipole_trl.envs.mjcf import SceneBuilder, fmt
from dipole_trl.envs.tabletop import TabletopSim

__all__ = ["StackCubeEnv", "grasp_yaw"]


def grasp_yaw(yaw: float, period: float = math.pi / 2) -> float:
    """The hand yaw closest to zero that is aligned with an object symmetric under ``period``."""
    return math.remainder(yaw, period)


def cube_xml(name: str, half: float, rgba, mass: float = 0.05) -> str:
    """A free cube body of half-size ``half``."""
    return (
        f'<body name="{name}" pos="0 0 1"><freejoint name="{name}"/>'
        f'<geom name="{name}" type="box" size="{fmt((half, half, half))}" mass="{fmt(mass)}" '
        f'rgba="{fmt(rgba)}" friction="1 0.01 0.001" condim="4"/></body>'
    )


class StackCubeEnv(TabletopSim):
    """Stack the red cube on the green cube.

    Goal: grasp the red cube, lift it, put it on top of the green cube and let go.

    Observations: RGB-D camera, intrinsics, extrinsics, proprioception (see
    :class:`~dipole_trl.envs.tabletop.TabletopSim`).

    Success: the red cube rests on the green one (horizontal offset < 2 cm, height
    difference within 1 cm of a cube side) and no finger touches it. Each cube is placed
    in a 44 x 32 cm region with any yaw, at least 12 cm apart.
    """

    TASK = "stack_cube"
    MAX_STEPS = 120
    HALF = 0.022
    MIN_GAP = 0.12
    PLACEMENT = CellPool(
        "cube_pose", low=(-0.22, -0.16, -0.78), high=(0.22, 0.16, 0.78), bins=(4, 4, 2)
    )
    UNSEEN = ((-0.22, 0.18, -0.78), (0.22, 0.26, 0.78))

    def _build_task(self, scene: SceneBuilder) -> None:
        scene.add_body(cube_xml("red_cube", self.HALF, (0.85, 0.12, 0.1, 1)))
        scene.add_body(cube_xml("green_cube", self.HALF, (0.15, 0.65, 0.2, 1)))

    def _object_colours(self):
        return {
            "red_cube": ((0.85, 0.12, 0.1), ("red_cube",)),
            "green_cube": ((0.15, 0.65, 0.2), ("green_cube",)),
        }

    def _place(self, rng: np.random.Generator, region: str) -> None:
        red = self.sample_placement(rng, region)
        for _ in range(100):
            green = self.PLACEMENT.sample(rng, "iid" if region == "unseen" else region)
            if np.linalg.norm(green[:2] - red[:2]) >= self.MIN_GAP:
                break
        self.set_free_body("red_cube", (red[0], red[1], self.HALF + 0.0005), red[2])
        self.set_free_body("green_cube", (green[0], green[1], self.HALF + 0.0005), green[2])

    def _is_success(self) -> bool:
        red, _ = self.body_pose_table("red_cube")
        green, _ = self.body_pose_table("green_cube")
        on_top = (
            np.linalg.norm(red[:2] - green[:2]) < 0.02
            and abs(red[2] - green[2] - 2 * self.HALF) < 0.01
        )
        return bool(on_top and not self.touching(self._finger_geoms, {self.geom_id("red_cube")}))

    def _expert_plan(self) -> list[Waypoint]:
        (rx, ry, _), ryaw = self.body_pose_table("red_cube")
        (gx, gy, _), _ = self.body_pose_table("green_cube")
        yaw = grasp_yaw(ryaw)
        opened, grasp_z = 0.04, 0.008
        place_z = grasp_z + 2 * self.HALF + 0.006
        return [
            self.waypoint((rx, ry, 0.12), yaw, opened, speed=0.03),
            self.waypoint((rx, ry, grasp_z), yaw, opened, speed=0.02, tol=0.008),
            self.waypoint((rx, ry, grasp_z), yaw, 0.0, hold=5),
            self.waypoint((rx, ry, 0.14), yaw, 0.0, speed=0.025),
            self.waypoint((gx, gy, 0.14), yaw, 0.0, speed=0.025),
            self.waypoint((gx, gy, place_z), yaw, 0.0, speed=0.015, tol=0.008, hold=2),
            self.waypoint((gx, gy, place_z), yaw, opened, hold=4),
            self.waypoint((gx, gy, 0.14), yaw, opened, speed=0.02),
        ]
