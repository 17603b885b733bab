"""The tabletop suite's simulator core: physics, randomization, camera, scripted expert.

A task subclasses :class:`TabletopSim`, sets its class constants and writes four hooks::

    _build_task(scene)      add its objects and fixtures to the MJCF (SceneBuilder)
    _place(rng, region)     lay them out in the table frame for a new episode
    _is_success()           the success test of its docstring
    _expert_plan()          the privileged expert's waypoints for this episode

One control step (20 Hz) holds the action for ``SUBSTEPS`` physics steps of 2 ms. The
action is absolute, in the world frame: end-effector position (3), quaternion ``w, x, y,
z`` (4, normalised here), finger targets (2, metres, 0 = closed). Proprio: end-effector
position (3), quaternion (4, w >= 0), finger positions (2).

The core implements :class:`~dipole_trl.envs.core.Simulator` and knows nothing of
TorchRL or Gymnasium: ``make_env`` wraps it in
:class:`~dipole_trl.envs.torchrl_env.SimEnv`, the Gymnasium ids in
:class:`~dipole_trl.envs.gym.SimGymEnv`.

Kept whole: the suite's one simulator class, whose scene build, table frame, randomization,
reset and rate-limited step all read and write the same MuJoCo model, data and ids, so
that a task subclasses one class (the scene, the randomization draws and the expert are
already modules of their own: ``scene.py``, ``randomization.py``, ``experts.py``).
"""

from __future__ import annotations

import colorsys
import logging
import math

import mujoco
import numpy as np

from dipole_trl.envs.camera import RgbdCamera, look_at_quat
from dipole_trl.envs.core import SimulatorBase, check_finite_action
from dipole_trl.envs.experts import Waypoint, WaypointExpert
from dipole_trl.envs.randomization import (
    APPEARANCE_POOLS,
    Appearance,
    CameraPose,
    CellPool,
    jitter_colour,
    sample_appearance,
    sample_camera,
    sample_table_yaw,
)
from dipole_trl.envs.mjcf import FINGER_MAX, TABLE_HALF, TABLE_HEIGHT, SceneBuilder, yaw_quat

__all__ = ["BENCHMARK_VERSION", "TASK_VARIANTS", "VARIANTS", "TabletopSim"]

logger = logging.getLogger(__name__)

# Raised whenever scenes, dynamics or experts change what an episode is; Gymnasium ids
# (``-v2``) and demonstration datasets carry it, so that stale data is never reused.
# 1: the arm's speed limit (MAX_TRANSLATION, MAX_ROTATION), the point cloud cropped
# above the table top, the close_box expert keeping the hand's yaw.
# 2: held-out placements are a band of the placement box (not interleaved cells), ordered
# camera / specular pools hold out their extremes and table yaw an arc; the pick tasks'
# distractors always draw training cells; observations and demonstrations carry
# ("observation", "point_color").
# 3 (pick-and-place tasks only; the others stay at 2): the hand starts from a home pose
# jittered per episode (TabletopSim.HOME_JITTER).
# 4 (pick-and-place tasks only): the objects in slots (tasks/pick_place.py).
# 3 for the others, 5 for pick-and-place: at L1 and L2 the table turns under a layout that
# stays fixed in the world, since the paper's L1 turns the table as a visual change; until
# then the layout turned with the table, which carried the slots over the whole table
# (docs/results.md, section (c)). L0 episodes did not change (TabletopSim.LEVEL_SINCE).
# Each task records its own version (its class's BENCHMARK_VERSION); this constant is the
# version of the tasks that keep the common default.
BENCHMARK_VERSION = 3

# Zero-shot variants (the paper's Table 5). Receptacle swaps and layout variants (``scatter``, ``shuffled``) apply to pick-and-place
# tasks only.
VARIANTS: tuple[str, ...] = (
    "bowl", "cup", "drawer", "light", "unseen_region", "scatter", "shuffled"
)  # fmt: skip
TASK_VARIANTS = ("bowl", "cup", "drawer", "scatter", "shuffled")
_SURFACE_GEOMS = {
    "wall": ("wall_n", "wall_s", "wall_e", "wall_w"),
    "floor": ("floor",),
    "table": ("table_top", "table_leg0", "table_leg1", "table_leg2", "table_leg3"),
}
# MuJoCo's warnings that it found the state non-finite or exploding and reset it.
_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADCTRL,
)
_ACTION_LOW = np.array(
    [-TABLE_HALF - 0.1, -TABLE_HALF - 0.1, TABLE_HEIGHT - 0.05, -1, -1, -1, -1, 0, 0],
    dtype=np.float32,
)
_ACTION_HIGH = np.array(
    [TABLE_HALF + 0.1, TABLE_HALF + 0.1, TABLE_HEIGHT + 0.6, 1, 1, 1, 1, FINGER_MAX, FINGER_MAX],
    dtype=np.float32,
)


class TabletopSim(SimulatorBase):
    """A tabletop task with a floating parallel-jaw gripper and one RGB-D camera.

    The constructor is :class:`~dipole_trl.envs.core.SimulatorBase`'s; this class builds
    the scene (:meth:`_build`) and accepts the variants of its task.

    Args:
        level: randomization level, ``"L0"``, ``"L1"`` or ``"L2"`` (see
            :mod:`dipole_trl.envs.randomization`).
        split: ``"iid"`` (training pools) or ``"ood"`` (held-out pools).

    Keyword Args:
        image_size: the side of the square RGB-D images, pixels.
        variant: a zero-shot variant from ``VARIANTS`` or ``None``.
        render: ``False`` builds no camera (fast privileged rollouts).
        expert: ``True`` plans the scripted expert at every reset (:meth:`expert_action`).

    Raises:
        ValueError: unknown level, split or variant (the message lists the valid ones).

    Examples:
        >>> from dipole_trl.envs.tasks.close_box import CloseBoxEnv
        >>> sim = CloseBoxEnv("L0", "iid", image_size=32, expert=True)
        >>> sim.reset(episode_seed=0)
        >>> sim.observe()["rgb"].shape, sim.step(sim.expert_action())
        ((32, 32, 3), False)
        >>> sim.close()
    """

    TASK: str = ""
    MAX_STEPS: int = 100
    IMAGE_SIZE: int = 256  # the paper's frames
    SUBSTEPS: int = 25
    CONTROL_DT: float = 0.05
    # The arm's speed limits per control step (0.8 m/s and 5 rad/s at 20 Hz); every
    # expert moves slower (at most 0.03 m and 0.2 rad a step).
    MAX_TRANSLATION: float = 0.04
    #: The expert continues from the executed command (DART demonstrations) when True.
    EXPERT_FOLLOWS_EXECUTION: bool = False
    MAX_ROTATION: float = 0.25
    # Gripper start, world frame, metres above the table centre. The robot is not on the
    # table, so it does not turn with the table's yaw; it waits behind and above the
    # workspace, out of the way of the camera.
    HOME: tuple[float, float, float] = (0.0, 0.2, 0.42)
    # Half-widths (metres, world x y z) of the uniform box the home is drawn from per
    # episode, as robosuite / LIBERO add noise to the arm's initial joints. Zero keeps one
    # fixed home: then every demonstration's hand passes through positions that name its
    # layout, and a policy can follow the hand instead of reading the scene.
    HOME_JITTER: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Placement of the task's main object (split by cell) and the zero-shot unseen region.
    PLACEMENT: CellPool | None = None
    UNSEEN: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    # Zero-shot receptacle swaps this task accepts (pick-and-place tasks set them).
    RECEPTACLE_VARIANTS: tuple[str, ...] = ()
    # Layout variants this task accepts (pick-and-place tasks: scatter, shuffled).
    LAYOUT_VARIANTS: tuple[str, ...] = ()
    # World-frame crop of the point cloud: the air above the table top, 5 mm up, as DP3
    # crops its clouds. With the table in, ~90 % of the points lay on the bare table
    # top and ~50 of 512 on the objects and the hand.
    WORKSPACE: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (-TABLE_HALF, -TABLE_HALF, TABLE_HEIGHT + 0.005),
        (TABLE_HALF, TABLE_HALF, TABLE_HEIGHT + 0.45),
    )
    # What the demonstration datasets record about the suite.
    BENCHMARK_VERSION: int = BENCHMARK_VERSION
    # Levels whose episodes have not changed since an earlier version -> that version:
    # their data and results stay valid (envs.make.benchmark_version_of).
    LEVEL_SINCE: dict[str, int] = {"L0": 2}
    ACTION_DOC = (
        "ee position (3), ee quaternion wxyz (4), finger targets (2); absolute, world frame"
    )
    PROPRIO_DOC = "ee position (3), ee quaternion wxyz (4), finger positions (2)"
    CAMERA_DOC = "one RGB-D camera; OpenGL axes; intrinsics and camera-to-world extrinsics per step"
    #: sizes of the action and proprioception vectors (ACTION_DOC, PROPRIO_DOC)
    action_dim = 9
    proprio_dim = 9

    def _check_variant(self, variant: str | None) -> str | None:
        if variant is not None:
            allowed = (
                tuple(v for v in VARIANTS if v not in TASK_VARIANTS)
                + self.RECEPTACLE_VARIANTS
                + self.LAYOUT_VARIANTS
            )
            if variant not in allowed:
                raise ValueError(
                    f"unknown variant {variant!r}; valid variants for {self.TASK} are "
                    f"{list(allowed)}"
                )
        return variant

    def _build(self) -> None:
        self.action_low, self.action_high = _ACTION_LOW.copy(), _ACTION_HIGH.copy()
        scene = SceneBuilder(self.TASK or type(self).__name__, offscreen=max(256, self.image_size))
        scene.add_room_and_table()
        scene.add_gripper()
        scene.add_camera()
        self._build_task(scene)
        self.model = mujoco.MjModel.from_xml_string(scene.to_xml())
        self.data = mujoco.MjData(self.model)
        self._ids()
        self.camera = (
            RgbdCamera(self.model, "front", self.image_size, self.image_size)
            if self.render
            else None
        )
        self.table_yaw = 0.0
        self.appearance: Appearance | None = None
        self.camera_pose: CameraPose | None = None
        self._expert: WaypointExpert | None = None
        self._steps = 0

    # ------------------------------------------------------------------ hooks
    def _build_task(self, scene: SceneBuilder) -> None:
        raise NotImplementedError

    def _place(self, rng: np.random.Generator, region: str) -> None:
        """Lays out the task's objects; ``region`` is the split, or ``"unseen"``."""
        raise NotImplementedError

    def _is_success(self) -> bool:
        raise NotImplementedError

    def _expert_plan(self) -> list[Waypoint]:
        raise NotImplementedError

    def _object_colours(self) -> dict[str, tuple[tuple[float, float, float], tuple[str, ...]]]:
        """Object name -> (base colour, its geoms); jittered within its class at L1+."""
        return {}

    def sample_placement(self, rng: np.random.Generator, region: str) -> np.ndarray:
        """A draw from ``PLACEMENT`` (``region`` = split) or uniformly from ``UNSEEN``."""
        if region == "unseen":
            low, high = (np.asarray(b, float) for b in self.UNSEEN)
            return low + rng.random(len(low)) * (high - low)
        return self.PLACEMENT.sample(rng, region)

    # ------------------------------------------------------------------ ids, specs
    def _ids(self) -> None:
        m = self.model
        self._mocap = m.body_mocapid[self.body_id("ee_target")]
        self._hand = self.body_id("hand")
        self._hand_qpos = m.jnt_qposadr[self.joint_id("hand")]
        self._hand_dof = m.jnt_dofadr[self.joint_id("hand")]
        self._fingers_qpos = [
            m.jnt_qposadr[self.joint_id(f"finger_{s}")] for s in ("left", "right")
        ]
        self._table = self.body_id("table")
        self._cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "front")
        self._finger_geoms = {self.geom_id("finger_left"), self.geom_id("finger_right")}

    def body_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise KeyError(f"no body {name!r} in the {self.TASK} model")
        return i

    def geom_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if i < 0:
            raise KeyError(f"no geom {name!r} in the {self.TASK} model")
        return i

    def joint_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if i < 0:
            raise KeyError(f"no joint {name!r} in the {self.TASK} model")
        return i

    # ------------------------------------------------------------------ frames
    # The table frame sits at the centre of the table top with the world's axes: the
    # table turns under it (L1+, ``table_yaw``), the layout and the robot do not.
    def table_to_world(self, p) -> np.ndarray:
        """A table-frame point (metres) in the world frame."""
        x, y, z = p
        return np.array([x, y, TABLE_HEIGHT + z])

    def world_to_table(self, p) -> np.ndarray:
        x, y, z = p
        return np.array([x, y, z - TABLE_HEIGHT])

    def set_free_body(self, body: str, pos_table, yaw_table: float = 0.0) -> None:
        """Puts a free-jointed body at a table-frame position and yaw, at rest."""
        b = self.body_id(body)
        adr = self.model.jnt_qposadr[self.model.body_jntadr[b]]
        self.data.qpos[adr : adr + 3] = self.table_to_world(pos_table)
        self.data.qpos[adr + 3 : adr + 7] = yaw_quat(yaw_table)
        dof = self.model.jnt_dofadr[self.model.body_jntadr[b]]
        self.data.qvel[dof : dof + 6] = 0.0

    def set_static_body(self, body: str, pos_table, yaw_table: float = 0.0) -> None:
        """Moves a joint-less body (a fixture) to a table-frame position and yaw."""
        b = self.body_id(body)
        self.model.body_pos[b] = self.table_to_world(pos_table)
        self.model.body_quat[b] = yaw_quat(yaw_table)

    def body_pose_table(self, body: str) -> tuple[np.ndarray, float]:
        """A body's position and yaw in the table frame."""
        b = self.body_id(body)
        q = self.data.xquat[b]
        yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
        return self.world_to_table(self.data.xpos[b]), yaw

    def waypoint(self, p_table, yaw_table: float, fingers: float, **kwargs) -> Waypoint:
        """A :class:`Waypoint` from a table-frame position and yaw."""
        return Waypoint(self.table_to_world(p_table), yaw_table, fingers, **kwargs)

    def touching(self, geom_ids, other_ids=None) -> bool:
        """Whether any geom of ``geom_ids`` is in contact (with one of ``other_ids``; default any)."""
        geom_ids = set(geom_ids)
        for c in self.data.contact[: self.data.ncon]:
            pair = (int(c.geom1), int(c.geom2))
            for a, b in (pair, pair[::-1]):
                if a in geom_ids and (other_ids is None or b in other_ids):
                    return True
        return False

    def penetrations(self, tol: float = 0.002) -> list[tuple[str, str, float]]:
        """Contacts deeper than ``tol`` metres: ``(geom1, geom2, distance)`` (after ``mj_forward``)."""
        out = []
        for c in self.data.contact[: self.data.ncon]:
            if c.dist < -tol:
                out.append(
                    (self.model.geom(c.geom1).name, self.model.geom(c.geom2).name, float(c.dist))
                )
        return out

    # ------------------------------------------------------------------ randomization
    def _apply_scene(self, rng: np.random.Generator) -> None:
        self.appearance = sample_appearance(rng, self.level, self.split)
        self.table_yaw = sample_table_yaw(rng, self.level, self.split)
        self.camera_pose = sample_camera(rng, self.level, self.split)
        m = self.model
        for surface, geoms in _SURFACE_GEOMS.items():
            tex, tint, specular = self.appearance.surfaces[surface]
            mat = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, f"{surface}_mat{tex}")
            m.mat_rgba[mat] = (*tint, 1.0)
            m.mat_specular[mat] = specular
            for g in geoms:
                m.geom_matid[self.geom_id(g)] = mat
        jitter_pool = APPEARANCE_POOLS["object_jitter"]
        for rgb, geoms in self._object_colours().values():
            jitter = (0.0, 1.0, 1.0) if self.level == "L0" else jitter_pool.sample(rng, self.split)
            for geom in geoms:
                m.geom_rgba[self.geom_id(geom)] = jitter_colour(rgb, jitter)
        m.body_quat[self._table] = yaw_quat(self.table_yaw)
        eye = self.camera_pose.eye()
        m.cam_pos[self._cam] = eye
        m.cam_quat[self._cam] = look_at_quat(eye, np.asarray(self.camera_pose.target))
        m.cam_fovy[self._cam] = self.camera_pose.fovy

    def _cycle_light(self) -> None:
        if self.variant == "light":
            rgb = colorsys.hsv_to_rgb((self._steps * 0.05) % 1.0, 0.8, 0.9)
            self.model.light_diffuse[0] = rgb
            self.model.light_diffuse[1] = np.asarray(rgb) * 0.5

    def home_position(self, episode_seed: int) -> np.ndarray:
        """The hand's start (world frame, metres) in the episode of ``episode_seed``.

        Drawn from its own stream of the seed, so that jittering the home leaves every
        layout of the seed as it was.
        """
        home = np.array([self.HOME[0], self.HOME[1], TABLE_HEIGHT + self.HOME[2]])
        jitter = np.asarray(self.HOME_JITTER, dtype=np.float64)
        if jitter.any():
            rng = np.random.default_rng([int(episode_seed), 1])
            home = home + rng.uniform(-jitter, jitter)
        return home

    def _home_gripper(self, home: np.ndarray) -> None:
        quat = yaw_quat(0.0)
        self.data.mocap_pos[self._mocap] = home
        self.data.mocap_quat[self._mocap] = quat
        self.data.qpos[self._hand_qpos : self._hand_qpos + 3] = home
        self.data.qpos[self._hand_qpos + 3 : self._hand_qpos + 7] = quat
        for adr in self._fingers_qpos:
            self.data.qpos[adr] = FINGER_MAX
        self.data.ctrl[:] = FINGER_MAX

    def reset(self, episode_seed: int, episode: tuple[int, int] | None = None) -> None:
        """Lays out the episode of ``episode_seed``; retries interpenetrating layouts.

        Raises:
            RuntimeError: no layout without interpenetration was found in 50 tries.
        """
        self.episode_seed = int(episode_seed)
        rng = np.random.default_rng(episode_seed)
        mujoco.mj_resetData(self.model, self.data)
        self._apply_scene(rng)
        region = "unseen" if self.variant == "unseen_region" else self.split
        home = self.home_position(episode_seed)
        for _ in range(50):
            self._home_gripper(home)
            self._place(rng, region)
            mujoco.mj_forward(self.model, self.data)
            bad = self.penetrations()
            if not bad:
                break
            logger.debug("resampling a layout of %s with contacts %s", self.TASK, bad)
        else:
            raise RuntimeError(
                f"{self.TASK}: no layout without interpenetration in 50 tries, last {bad}"
            )
        mujoco.mj_step(self.model, self.data, nstep=10)  # let resting contacts settle
        self._steps = 0
        self.unstable = False
        self._cycle_light()
        mujoco.mj_forward(self.model, self.data)
        if self.expert:
            self._expert = WaypointExpert(
                self._expert_plan(),
                self.data.mocap_pos[self._mocap].copy(),
                0.0,  # the hand's home yaw (world frame): the expert turns from there
                FINGER_MAX,
            )

    def step(self, action: np.ndarray) -> bool:
        """Applies one 9-d action (clipped to the action bounds) for a control step; returns
        whether the task is solved."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (9,):
            raise ValueError(f"action: got shape {list(np.shape(action))}, expected [9]")
        check_finite_action(a)  # NaN makes MuJoCo reset the state, which can look solved
        a = np.clip(a, self.action_low, self.action_high)
        quat = a[3:7]
        norm = np.linalg.norm(quat)
        quat = quat / norm if norm > 1e-6 else np.array([1.0, 0, 0, 0])
        pos, quat = self._rate_limited(a[:3], quat)
        self.data.mocap_pos[self._mocap] = pos
        self.data.mocap_quat[self._mocap] = quat
        self.data.ctrl[:2] = a[7:9]
        mujoco.mj_step(self.model, self.data, nstep=self.SUBSTEPS)
        self._steps += 1
        # MuJoCo resets an unstable simulation itself (and warns); the episode is lost
        self.unstable |= any(self.data.warning[w].number > 0 for w in _INSTABILITY_WARNINGS)
        self._cycle_light()
        mujoco.mj_forward(self.model, self.data)
        return bool(self._is_success())

    def _rate_limited(self, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Moves the commanded hand pose towards ``(pos, quat)`` at the arm's bounded speed.

        A real arm cannot jump: the target advances at most ``MAX_TRANSLATION`` metres and
        ``MAX_ROTATION`` radians per control step (slerp), so an action far away is
        approached over several steps instead of swept through in one.
        """
        cur_pos = self.data.mocap_pos[self._mocap].astype(np.float64)
        cur_quat = self.data.mocap_quat[self._mocap].astype(np.float64)
        delta = pos - cur_pos
        dist = float(np.linalg.norm(delta))
        if dist > self.MAX_TRANSLATION:
            pos = cur_pos + delta * (self.MAX_TRANSLATION / dist)
        dot = float(np.dot(cur_quat, quat))
        if dot < 0.0:  # q and -q are the same rotation: take the short way
            quat, dot = -quat, -dot
        angle = 2.0 * math.acos(min(1.0, dot))
        if angle > self.MAX_ROTATION:
            t = self.MAX_ROTATION / angle
            half = angle / 2.0
            quat = (math.sin((1 - t) * half) * cur_quat + math.sin(t * half) * quat) / math.sin(
                half
            )
            quat = quat / np.linalg.norm(quat)
        return pos, quat

    def proprio(self) -> np.ndarray:
        """End-effector position (3), quaternion (4, w >= 0), finger positions (2): float32 [9]."""
        q = self.data.xquat[self._hand].copy()
        if q[0] < 0:
            q = -q
        fingers = [self.data.qpos[a] for a in self._fingers_qpos]
        return np.concatenate([self.data.xpos[self._hand], q, fingers]).astype(np.float32)

    def expert_action(self) -> np.ndarray:
        """The scripted expert's next action (needs ``expert=True``)."""
        if self._expert is None:
            raise RuntimeError(
                f"{self.TASK} was built with expert=False; pass expert=True to make_env"
            )
        # DART data (dipole_trl.data.dart) sets EXPERT_FOLLOWS_EXECUTION: the expert then
        # continues from what the last action set; evaluation oracles keep their own plan.
        commanded = (
            self.data.mocap_pos[self._mocap].copy() if self.EXPERT_FOLLOWS_EXECUTION else None
        )
        return self._expert.act(self.data.xpos[self._hand].copy(), commanded)

    @property
    def expert_waypoints_done(self) -> int:
        """How many of the scripted expert's waypoints it has finished (needs ``expert=True``)."""
        if self._expert is None:
            raise RuntimeError(f"{self.TASK} was built with expert=False: it has no expert")
        return self._expert.index

    def observe(self) -> dict[str, np.ndarray]:
        """``proprio`` float32 [9] and, with a camera, ``rgb`` uint8 [H, W, 3], ``depth``
        float32 [H, W] (metres), ``intrinsics`` [3, 3], ``extrinsics`` [4, 4] camera-to-world."""
        obs = {"proprio": self.proprio()}
        if self.camera is not None:
            obs["rgb"], obs["depth"] = self.camera.render(self.data)
            obs["intrinsics"] = self.camera.intrinsics()
            obs["extrinsics"] = self.camera.extrinsics(self.data)
        return obs

    def close(self) -> None:
        """Frees the renderer (idempotent)."""
        if getattr(self, "camera", None) is not None:
            self.camera.close()
            self.camera = None

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(task={self.TASK!r}, level={self.level!r}, split={self.split!r}, "
            f"image_size={self.image_size}, variant={self.variant!r})"
        )
