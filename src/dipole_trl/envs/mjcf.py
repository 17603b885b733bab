"""The tabletop's MJCF document: a room, a table, a floating parallel-jaw gripper, one camera.

The scene is written as MJCF text and loaded with ``mujoco.MjModel.from_xml_string``,
which every MuJoCo release from 3.3 to 4.x reads the same way (``MjSpec``'s Python API
changed between those releases, the XML schema used here did not).

Frames and units (metres, radians, quaternions ``w, x, y, z``)::

    world   z up, floor at z = 0, the table centred on the z axis
    table   origin at the centre of the table top (z = TABLE_HEIGHT in the world),
            axes of the world; every task lays out its objects in this frame. At L1 and
            above the table turns about z under it (the table yaw), the layout does not
    hand    origin between the fingertips; identity orientation = fingers pointing
            down (-z), closing along the hand's x axis

Everything a task adds goes through :class:`SceneBuilder`, which collects assets,
bodies and contact exclusions and renders them into one document.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = [
    "TABLE_HEIGHT",
    "TABLE_HALF",
    "FINGER_MAX",
    "SURFACE_TEXTURES",
    "SceneBuilder",
    "fmt",
]

TABLE_HEIGHT = 0.75
TABLE_HALF = 0.45
FINGER_MAX = 0.05
ROOM_HALF = 2.0
ROOM_HEIGHT = 2.6
PALM_HEIGHT = 0.085  # palm underside above the fingertips

# Builtin textures every surface can wear (level L1 swaps them with geom_matid).
SURFACE_TEXTURES: tuple[dict[str, str], ...] = (
    {
        "builtin": "flat",
        "mark": "random",
        "random": "0.3",
        "markrgb": "0.85 0.85 0.85",
        "rgb1": "1 1 1",
        "rgb2": "1 1 1",
    },
    {"builtin": "checker", "rgb1": "1 1 1", "rgb2": "0.75 0.75 0.75"},
    {"builtin": "gradient", "rgb1": "1 1 1", "rgb2": "0.55 0.55 0.55"},
    {
        "builtin": "checker",
        "mark": "edge",
        "markrgb": "0.6 0.6 0.6",
        "rgb1": "1 1 1",
        "rgb2": "0.9 0.9 0.9",
    },
)


def fmt(values: float | Sequence[float]) -> str:
    """MJCF number list: ``fmt((1, 0.5))`` -> ``"1 0.5"``."""
    if isinstance(values, (int, float)):
        values = (values,)
    return " ".join(f"{float(v):.6g}" for v in values)


class SceneBuilder:
    """Collects the pieces of one MJCF document.

    Args:
        name: the model name.

    Keyword Args:
        timestep: the physics step in seconds (the env runs several per control step).
        offscreen: the largest image side rendered offscreen, in pixels.

    Examples:
        >>> import mujoco
        >>> scene = SceneBuilder("demo")
        >>> scene.add_room_and_table()
        >>> scene.add_gripper()
        >>> scene.add_camera()
        >>> model = mujoco.MjModel.from_xml_string(scene.to_xml())
        >>> model.nmocap
        1
    """

    def __init__(self, name: str, *, timestep: float = 0.002, offscreen: int = 512) -> None:
        self.name = name
        self.timestep = timestep
        self.offscreen = offscreen
        self.assets: list[str] = []
        self.world: list[str] = []
        self.contact: list[str] = []
        self.equality: list[str] = []
        self.actuators: list[str] = []

    # ------------------------------------------------------------------ room, table
    def add_room_and_table(self) -> None:
        """Floor, four walls, a ceiling light and a square table with four legs.

        Declares ``len(SURFACE_TEXTURES)`` materials per surface (``wall_mat{i}``,
        ``floor_mat{i}``, ``table_mat{i}``) so that appearance randomization can swap
        textures at run time through ``geom_matid`` without recompiling.
        """
        for surface, scale in (("wall", "3 3"), ("floor", "6 6"), ("table", "2 2")):
            for i, tex in enumerate(SURFACE_TEXTURES):
                attrs = " ".join(f'{k}="{v}"' for k, v in tex.items())
                self.assets.append(
                    f'<texture name="{surface}_tex{i}" type="2d" width="64" height="64" {attrs}/>'
                )
                self.assets.append(
                    f'<material name="{surface}_mat{i}" texture="{surface}_tex{i}" texrepeat="{scale}"'
                    f' rgba="0.8 0.8 0.8 1" specular="0.1" reflectance="0"/>'
                )
        h, r = ROOM_HEIGHT / 2, ROOM_HALF
        self.world.append(
            '<light name="sun" pos="0.3 -0.6 2.4" dir="-0.1 0.25 -1" directional="false" '
            'castshadow="true" diffuse="0.75 0.75 0.75" specular="0.2 0.2 0.2" cutoff="70"/>'
        )
        self.world.append(
            '<light name="fill" pos="0 0 2.5" dir="0 0 -1" directional="true" '
            'castshadow="false" diffuse="0.35 0.35 0.35" specular="0 0 0"/>'
        )
        self.world.append(
            f'<geom name="floor" type="plane" size="{r} {r} 0.1" material="floor_mat1"/>'
        )
        for name, pos, size in (
            ("wall_n", (0, r, h), (r, 0.02, h)),
            ("wall_s", (0, -r, h), (r, 0.02, h)),
            ("wall_e", (r, 0, h), (0.02, r, h)),
            ("wall_w", (-r, 0, h), (0.02, r, h)),
        ):
            self.world.append(
                f'<geom name="{name}" type="box" pos="{fmt(pos)}" size="{fmt(size)}" material="wall_mat0"/>'
            )
        t, leg = 0.02, TABLE_HALF - 0.05
        legs = "".join(
            f'<geom name="table_leg{i}" type="box" pos="{fmt((sx * leg, sy * leg, -TABLE_HEIGHT / 2))}" '
            f'size="{fmt((0.025, 0.025, TABLE_HEIGHT / 2 - t))}" material="table_mat2"/>'
            for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1)))
        )
        self.world.append(
            f'<body name="table" pos="0 0 {fmt(TABLE_HEIGHT)}">'
            f'<geom name="table_top" type="box" pos="0 0 {-t}" size="{fmt((TABLE_HALF, TABLE_HALF, t))}" '
            f'material="table_mat0" friction="1 0.005 0.0001"/>{legs}</body>'
        )

    # ------------------------------------------------------------------ gripper
    def add_gripper(self) -> None:
        """A floating parallel-jaw gripper welded to a mocap target.

        The hand has a free joint and gravity compensation; an equality weld pulls it
        to the mocap body ``ee_target``. Two fingers slide along the hand's x axis on
        position actuators ``finger_left`` / ``finger_right`` (0 = closed, FINGER_MAX =
        open); objects are held by contact and friction only.
        """
        pad = 'friction="2 0.05 0.001" condim="4" solref="0.005 1" material="gripper_pad"'
        self.assets.append('<material name="gripper_body" rgba="0.25 0.25 0.28 1" specular="0.4"/>')
        self.assets.append('<material name="gripper_pad" rgba="0.12 0.12 0.12 1"/>')
        fz = PALM_HEIGHT / 2

        def finger(side: str, sign: int) -> str:
            return (
                f'<body name="finger_{side}">'
                f'<joint name="finger_{side}" type="slide" axis="{sign} 0 0" range="0 {FINGER_MAX}" '
                f'damping="3" armature="0.01"/>'
                f'<geom name="finger_{side}" type="box" pos="{sign * 0.007} 0 {fmt(fz)}" '
                f'size="0.007 0.013 {fmt(fz + 0.003)}" mass="0.05" {pad}/></body>'
            )

        self.world.append(
            '<body name="ee_target" mocap="true" pos="0 0 1.1"><site name="ee_target" size="0.005" '
            'rgba="1 0 0 0" group="4"/></body>'
        )
        self.world.append(
            '<body name="hand" pos="0 0 1.1" gravcomp="1"><freejoint name="hand"/>'
            f'<geom name="palm" type="box" pos="0 0 {fmt(PALM_HEIGHT + 0.015)}" size="0.065 0.02 0.015" '
            'mass="0.6" material="gripper_body"/>'
            f'<geom name="wrist" type="cylinder" pos="0 0 {fmt(PALM_HEIGHT + 0.06)}" size="0.02 0.03" '
            'mass="0.2" material="gripper_body"/>'
            '<site name="tcp" size="0.004" rgba="0 1 0 0" group="4"/>'
            f"{finger('left', -1)}{finger('right', 1)}</body>"
        )
        self.contact.append('<exclude body1="finger_left" body2="finger_right"/>')
        self.equality.append('<weld body1="ee_target" body2="hand" solref="0.01 1"/>')
        for side in ("left", "right"):
            self.actuators.append(
                f'<position name="finger_{side}" joint="finger_{side}" kp="400" '
                f'ctrlrange="0 {FINGER_MAX}" forcerange="-25 25"/>'
            )

    # ------------------------------------------------------------------ camera
    def add_camera(self, name: str = "front", fovy: float = 45.0) -> None:
        """A fixed world camera; its pose is set at run time through ``cam_pos``/``cam_quat``."""
        self.world.append(f'<camera name="{name}" pos="0 -1 1.5" fovy="{fmt(fovy)}" mode="fixed"/>')

    # ------------------------------------------------------------------ helpers for tasks
    def add_body(self, xml: str) -> None:
        """Adds a world child written in MJCF (a task's object or fixture)."""
        self.world.append(xml)

    def add_asset(self, xml: str) -> None:
        self.assets.append(xml)

    def to_xml(self) -> str:
        """The whole document."""
        off = self.offscreen
        return (
            f'<mujoco model="{self.name}">'
            '<compiler angle="radian" autolimits="true"/>'
            f'<option timestep="{fmt(self.timestep)}" integrator="implicitfast" cone="elliptic" '
            'impratio="5"/>'
            f'<visual><global offwidth="{off}" offheight="{off}"/>'
            '<quality offsamples="0" shadowsize="512"/>'
            '<map znear="0.01" zfar="20"/><headlight ambient="0.25 0.25 0.25" diffuse="0.3 0.3 0.3"/>'
            "</visual>"
            '<default><geom solref="0.004 1"/></default>'
            f"<asset>{''.join(self.assets)}</asset>"
            f"<worldbody>{''.join(self.world)}</worldbody>"
            f"<contact>{''.join(self.contact)}</contact>"
            f"<equality>{''.join(self.equality)}</equality>"
            f"<actuator>{''.join(self.actuators)}</actuator>"
            "</mujoco>"
        )


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion ``(w, x, y, z)`` of a rotation by ``yaw`` radians about +z."""
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
