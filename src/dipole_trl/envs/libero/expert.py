"""Privileged scripted expert of the LIBERO-Object pick-and-place tasks.

The expert reads the MuJoCo state only (body, site and geom poses, the finger joints) and
returns the 7-d action of robosuite's ``OSC_POSE`` delta controller::

    action[:3]   end-effector position delta, 1.0 = POS_STEP metres (world frame); the
                 arm covers about a quarter of a full command per 20 Hz step
    action[3:6]  axis-angle rotation delta, 1.0 = ROT_STEP radians (world frame)
    action[6]    gripper, -1 open, +1 close

Phases (each a proportional step towards a target, clipped to [-1, 1])::

    APPROACH  up to the travel height (above every obstacle), then over the object's
              centre, the hand pointing down and turned to the grasp yaw
    DESCEND   down to the grasp height, still tracking the object's centre and yaw
    CLOSE     the fingers close for CLOSE_STEPS steps
    LIFT      up until the held object clears every obstacle and the container's rim
    CARRY     over the container: the object's centre (not the hand's) over the region's
    LOWER     down until the object's bottom is RELEASE_HEIGHT above the region's floor
    RELEASE   the fingers open for RELEASE_STEPS steps
    DONE      still: zero motion, the gripper open

A phase ends when the hand (or the held object) is within a tolerance of the target or
after a step budget. While the object is meant to be held (LIFT, CARRY, LOWER) it is
checked every step: if it slipped out (its height below the hand changed, it left the
fingers, or the fingers closed on nothing) the expert opens and starts again at APPROACH.

The grasp height is computed per object from its collision geometry because the Panda's
fingers are short: the hand's own collision geometry begins about 3 cm above the grip
site, so the grip site can go at most that far below an object's top before the hand
lands on it. A soup can (7.6 cm) or a juice carton (13 cm) is therefore grasped near its
top (the grip site MAX_DEPTH below it), not at its centre, while a flat box (butter,
cream cheese, 1.7 cm) is grasped at mid-height, raised so the fingertips stay
FINGERTIP_CLEARANCE above its bottom (the floor). The grasp yaw closes the
fingers across the narrowest horizontal extent of the object's footprint when the
footprint is elongated (boxes), and keeps the current yaw for round objects (cans).

LIBERO's ``In`` predicate only tests the object's body position against the region's box,
so success usually holds already in LOWER, before the release; the object stays in after
it (it is released RELEASE_HEIGHT above the floor, inside the container's walls).

Everything is recomputed from ``data`` each step, so :meth:`PickPlaceExpert.action` may be
called from any state; the only memory is the phase, its step counter, the latched yaw
and the grasp's vertical offset (all cleared by :meth:`PickPlaceExpert.reset`).
"""

from __future__ import annotations

import enum
import math

import mujoco
import numpy as np

__all__ = ["Phase", "PickPlaceExpert"]

# Controller scaling (robosuite OSC_POSE, output_max).
POS_STEP = 0.05  # metres of end-effector motion per unit of action[:3]
ROT_STEP = 0.5  # radians of rotation per unit of action[3:6]

# Proportional gains: the fraction of the error commanded in one step.
POS_GAIN = 1.5
ROT_GAIN = 1.0

# Gripper geometry (Panda), relative to the grip site, metres.
FINGERTIP_DEPTH = 0.013  # the fingertips reach this far below the grip site
PAD_CENTRE = 0.003  # the finger pads are centred this far above the grip site
MAX_DEPTH = 0.019  # deepest the grip site goes below an object's top (the hand is ~0.03 up)
FINGERTIP_CLEARANCE = 0.002  # fingertips' height above the object's bottom (the floor)

# Motion plan, metres.
TRAVEL_CLEARANCE = 0.03  # fingertips (or a held object's bottom) above every obstacle
RELEASE_HEIGHT = 0.03  # the object's bottom above the container region's floor at release
XY_TOL = 0.008  # hand (or object) horizontal distance that counts as over the target
Z_TOL = 0.006  # vertical distance that counts as at the target height
YAW_TOL = 0.06  # radians of yaw error that counts as aligned
ELONGATION = 1.25  # footprint length / width above which the yaw is aligned with it

# Grasp checks, metres.
SLIP_TOL = 0.03  # change of the object's height below the hand that counts as a slip
HELD_RADIUS = 0.04  # horizontal distance of the object's centre from the hand when held
CLOSED_FINGERS = 0.002  # finger joint opening (each) below which nothing is between them
HOLD_GRACE_STEPS = 2  # steps after CLOSE (or a phase change) before the hold is checked

# Step budgets (20 Hz control steps).
CLOSE_STEPS = 8
RELEASE_STEPS = 6
DESCEND_STEPS = 40
LOWER_STEPS = 40

# Scene names (robosuite's Panda gripper and LIBERO's naming).
GRIP_SITE = "gripper0_grip_site"
FINGER_JOINTS = ("gripper0_finger_joint1", "gripper0_finger_joint2")
BODY_SUFFIX = "_main"
REGION_SUFFIX = "_contain_region"

_YAW_SAMPLES = np.linspace(0.0, math.pi, 180, endpoint=False)
_UNIT_CORNERS = np.array(
    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float
)


class Phase(enum.IntEnum):
    """The expert's phases, in order."""

    APPROACH = 0
    DESCEND = 1
    CLOSE = 2
    LIFT = 3
    CARRY = 4
    LOWER = 5
    RELEASE = 6
    DONE = 7


def _wrap_half_turn(angle: float) -> float:
    """``angle`` wrapped to [-pi/2, pi/2) (a parallel gripper is symmetric under a half turn)."""
    return (angle + math.pi / 2) % math.pi - math.pi / 2


def _axis_angle(rot: np.ndarray) -> np.ndarray:
    """Axis-angle vector [3] of the rotation matrix ``rot`` [3, 3]."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(-1))
    vec = np.empty(3)
    mujoco.mju_quat2Vel(vec, quat, 1.0)
    return vec


class _Shape:
    """World-frame collision corners of one body's subtree (root body ``body``)."""

    def __init__(self, model: mujoco.MjModel, body: int) -> None:
        geoms = [
            g
            for g in range(model.ngeom)
            if model.body_rootid[model.geom_bodyid[g]] == body
            and (model.geom_contype[g] or model.geom_conaffinity[g])
        ]
        if not geoms:
            raise ValueError(f"body {model.body(body).name!r} has no collision geoms")
        self.geoms = np.array(geoms)
        aabb = model.geom_aabb[self.geoms]  # [G, 6]: centre, half sizes (geom frame)
        self.local = aabb[:, None, :3] + _UNIT_CORNERS[None] * aabb[:, None, 3:]  # [G, 8, 3]

    def corners(self, data: mujoco.MjData) -> np.ndarray:
        """World corners [G * 8, 3] of the geoms' bounding boxes."""
        rot = data.geom_xmat[self.geoms].reshape(-1, 3, 3)
        pts = np.einsum("gij,gkj->gki", rot, self.local) + data.geom_xpos[self.geoms][:, None]
        return pts.reshape(-1, 3)


class PickPlaceExpert:
    """Privileged scripted expert that puts ``obj`` into ``container``'s contain region.

    It runs the phases of the module docstring (approach, descend, close, lift, carry,
    lower, release, done) on robosuite's ``OSC_POSE`` delta controller, reading only the
    MuJoCo state: the object's collision geoms give its footprint (grasp point and yaw)
    and its height (grasp height, per object), the container's collision geoms its rim,
    the site ``{container}_contain_region`` the target, the site ``gripper0_grip_site`` the
    hand. It is deterministic; call :meth:`reset` after each episode reset (or after an
    init state is set) and :meth:`action` once per control step.

    Args:
        model: the MuJoCo model of the LIBERO scene.
        data: its data; read, never written.
        obj: the object's name, e.g. ``"alphabet_soup_1"`` (its body is ``{obj}_main``).
        container: the container's name, e.g. ``"basket_1"`` (body ``{container}_main``,
            site ``{container}_contain_region``).

    Attributes:
        phase: the current :class:`Phase`.
    """

    def __init__(
        self, model: mujoco.MjModel, data: mujoco.MjData, obj: str, container: str
    ) -> None:
        self.model = model
        self.data = data
        obj_body = model.body(obj + BODY_SUFFIX).id
        container_body = model.body(container + BODY_SUFFIX).id
        self._obj = _Shape(model, obj_body)
        free_roots = {
            model.body_rootid[model.jnt_bodyid[j]]
            for j in range(model.njnt)
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
        }
        self._obstacles = [
            _Shape(model, b) for b in sorted(free_roots | {container_body}) if b != obj_body
        ]
        self._region = model.site(container + REGION_SUFFIX).id
        self._grip = model.site(GRIP_SITE).id
        self._fingers = [model.jnt_qposadr[model.joint(name).id] for name in FINGER_JOINTS]
        self.reset()

    def reset(self) -> None:
        """Starts a new episode at APPROACH (call after the scene's state was set)."""
        self.phase = Phase.APPROACH
        self._steps = 0
        self._yaw = self._hand_yaw()
        self._hang = 0.0  # grip site height above the object's bottom when grasped

    # --- state ------------------------------------------------------------------------

    def _hand_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._grip].copy()

    def _hand_rot(self) -> np.ndarray:
        return self.data.site_xmat[self._grip].reshape(3, 3)

    def _hand_yaw(self) -> float:
        """Angle of the fingers' closing axis (the grip site's x axis) in the xy plane."""
        axis = self._hand_rot()[:, 0]
        return math.atan2(axis[1], axis[0])

    @staticmethod
    def _footprint(pts: np.ndarray) -> tuple[np.ndarray, float, float, float]:
        """The horizontal footprint of the points ``pts`` [N, 3]: its centre xy [2], the
        yaw of its narrow axis (radians), its width (along it) and length (across), metres."""
        dirs = np.stack([np.cos(_YAW_SAMPLES), np.sin(_YAW_SAMPLES)], axis=1)
        proj = pts[:, :2] @ dirs.T  # [N, A]
        lo, hi = proj.min(0), proj.max(0)
        narrow = int(np.argmin(hi - lo))
        wide = (narrow + len(_YAW_SAMPLES) // 2) % len(_YAW_SAMPLES)
        centre = (lo + hi)[narrow] / 2 * dirs[narrow] + (lo + hi)[wide] / 2 * dirs[wide]
        width, length = (hi - lo)[narrow], (hi - lo)[wide]
        return centre, float(_YAW_SAMPLES[narrow]), float(width), float(length)

    def _grasp_height(self, bottom: float, top: float) -> float:
        """Grip-site height of the grasp: the pads at mid-height, raised so the hand stays
        above the top (at most MAX_DEPTH below it) and the fingertips above the bottom."""
        centred = (bottom + top) / 2 - PAD_CENTRE
        return max(centred, top - MAX_DEPTH, bottom + FINGERTIP_DEPTH + FINGERTIP_CLEARANCE)

    def _obstacle_top(self) -> float:
        """Highest point of every free body but the object, and of the container."""
        return max(float(s.corners(self.data)[:, 2].max()) for s in self._obstacles)

    def _region_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The container region's centre [3] and world half sizes [3]."""
        rot = self.data.site_xmat[self._region].reshape(3, 3)
        half = np.abs(rot @ self.model.site_size[self._region])
        return self.data.site_xpos[self._region].copy(), half

    def _finger_opening(self) -> float:
        """The smaller opening of the two finger joints, metres."""
        return float(min(abs(self.data.qpos[a]) for a in self._fingers))

    # --- control ----------------------------------------------------------------------

    def _command(self, target: np.ndarray, yaw: float, gripper: float) -> np.ndarray:
        """The clipped proportional action towards the grip-site ``target`` and ``yaw``."""
        out = np.zeros(7)
        out[:3] = POS_GAIN * (target - self._hand_pos()) / POS_STEP
        c, s = math.cos(yaw), math.sin(yaw)
        goal = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])  # columns x, y, z
        out[3:6] = ROT_GAIN * _axis_angle(goal @ self._hand_rot().T) / ROT_STEP
        out[6] = gripper
        return np.clip(out, -1.0, 1.0).astype(np.float32)

    def _aligned_yaw(self, narrow: float, width: float, length: float) -> float:
        """The grasp yaw: across the narrow axis of an elongated footprint (the half turn
        nearest the latched yaw), else the latched yaw."""
        if length < ELONGATION * width:
            return self._yaw
        return self._yaw + _wrap_half_turn(narrow - self._yaw)

    def _advance(self, phase: Phase) -> None:
        self.phase = phase
        self._steps = 0

    def _held(self, hand: np.ndarray, centre: np.ndarray, bottom: float) -> bool:
        """Whether the object still hangs where it was grasped, between open fingers."""
        return (
            abs(hand[2] - bottom - self._hang) < SLIP_TOL
            and float(np.linalg.norm(centre - hand[:2])) < HELD_RADIUS
            and self._finger_opening() > CLOSED_FINGERS
        )

    def action(self) -> np.ndarray:
        """The next action, float32 [7] in [-1, 1], from the current MuJoCo state."""
        self._steps += 1
        hand = self._hand_pos()
        pts = self._obj.corners(self.data)
        centre, narrow, width, length = self._footprint(pts)
        bottom, top = float(pts[:, 2].min()), float(pts[:, 2].max())
        travel = self._obstacle_top() + TRAVEL_CLEARANCE

        if self.phase in (Phase.LIFT, Phase.CARRY, Phase.LOWER) and self._steps > HOLD_GRACE_STEPS:
            if not self._held(hand, centre, bottom):
                self._advance(Phase.APPROACH)

        if self.phase == Phase.APPROACH:
            self._yaw = self._aligned_yaw(narrow, width, length)
            height = travel + FINGERTIP_DEPTH
            rising = hand[2] < height - 2 * Z_TOL  # rise first, then move over the object
            target = np.array([*(hand[:2] if rising else centre), height])
            if (
                not rising
                and np.linalg.norm(centre - hand[:2]) < XY_TOL
                and abs(_wrap_half_turn(self._hand_yaw() - self._yaw)) < YAW_TOL
            ):
                self._advance(Phase.DESCEND)
            return self._command(target, self._yaw, -1.0)

        if self.phase == Phase.DESCEND:
            self._yaw = self._aligned_yaw(narrow, width, length)
            grasp = self._grasp_height(bottom, top)
            target = np.array([*centre, grasp])
            if abs(hand[2] - grasp) < Z_TOL or self._steps > DESCEND_STEPS:
                self._hang = grasp - bottom
                self._advance(Phase.CLOSE)
            return self._command(target, self._yaw, -1.0)

        if self.phase == Phase.CLOSE:
            target = np.array([*hand[:2], bottom + self._hang])
            if self._steps >= CLOSE_STEPS:
                self._hang = hand[2] - bottom
                self._advance(Phase.LIFT)
            return self._command(target, self._yaw, 1.0)

        carry = travel + self._hang  # the held object's bottom clears every obstacle
        if self.phase == Phase.LIFT:
            target = np.array([*hand[:2], carry])
            if hand[2] > carry - 2 * Z_TOL:
                self._advance(Phase.CARRY)
            return self._command(target, self._yaw, 1.0)

        region, half = self._region_box()
        offset = region[:2] - centre  # move the object's centre, not the hand, over the region
        if self.phase == Phase.CARRY:
            target = np.array([*(hand[:2] + offset), carry])
            if np.linalg.norm(offset) < XY_TOL:
                self._advance(Phase.LOWER)
            return self._command(target, self._yaw, 1.0)

        if self.phase == Phase.LOWER:
            release = region[2] - half[2] + RELEASE_HEIGHT + self._hang
            target = np.array([*(hand[:2] + offset), release])
            if abs(hand[2] - release) < Z_TOL or self._steps > LOWER_STEPS:
                self._advance(Phase.RELEASE)
            return self._command(target, self._yaw, 1.0)

        if self.phase == Phase.RELEASE:
            if self._steps >= RELEASE_STEPS:
                self._advance(Phase.DONE)
            return self._command(hand, self._yaw, -1.0)

        out = np.zeros(7, dtype=np.float32)
        out[6] = -1.0
        return out
