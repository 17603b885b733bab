"""The shared machinery of every tabletop task: physics, randomization, observations, specs.

A task subclasses :class:`TabletopEnv`, sets its class constants and writes four hooks::

    _build_task(scene)      add its objects and fixtures to the MJCF (SceneBuilder)
    _place(rng, region)     lay them out in the table frame for a new episode
    _is_success()           the success test of its docstring
    _expert_plan()          the privileged expert's waypoints for this episode

One control step (20 Hz) holds the action for ``SUBSTEPS`` physics steps of 2 ms. The
action is absolute, in the world frame: end-effector position (3), quaternion ``w, x, y,
z`` (4, normalised here), finger targets (2, metres, 0 = closed).

Per-step observation (TensorDict entries, no batch dimension)::

    ("observation", "rgb")         uint8    [3, H, W]
    ("observation", "depth")       float32  [H, W]      metres along the optical axis
    ("observation", "intrinsics")  float32  [3, 3]
    ("observation", "extrinsics")  float32  [4, 4]      camera-to-world
    ("observation", "proprio")     float32  [9]         EE position, EE quaternion, fingers
    "expert_action"                float32  [9]         only with ``expert=True``
    "episode_index"                int64    [1]         only with ``expert=True``
    "reward" float32 [1] (1 on success), "done" / "terminated" / "truncated" / "success" bool [1]
"""

from __future__ import annotations

import colorsys
import logging
import math

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from dipole_trl.envs.camera import RgbdCamera, look_at_quat
from dipole_trl.envs.experts import Waypoint, WaypointExpert
from dipole_trl.envs.randomization import (
    APPEARANCE_POOLS,
    Appearance,
    CameraPose,
    CellPool,
    check_level,
    check_split,
    jitter_colour,
    sample_appearance,
    sample_camera,
    sample_table_yaw,
)
from dipole_trl.envs.scene import FINGER_MAX, TABLE_HALF, TABLE_HEIGHT, SceneBuilder, yaw_quat
from dipole_trl.keys import DEPTH_KEY, EXTRINSICS_KEY, INTRINSICS_KEY, PROPRIO_KEY, RGB_KEY

__all__ = [
    "BENCHMARK_VERSION",
    "TabletopEnv",
    "EXPERT_ACTION_KEY",
    "EPISODE_KEY",
    "VARIANTS",
    "episode_seed_of",
]

logger = logging.getLogger(__name__)

# Raised whenever scenes, dynamics or experts change what an episode is; Gymnasium ids
# (``-v1``) and demonstration datasets carry it, so that stale data is never reused.
# 1: the arm's speed limit (MAX_TRANSLATION, MAX_ROTATION), the point cloud cropped
# above the table top, the close_box expert keeping the hand's yaw.
BENCHMARK_VERSION = 1

EXPERT_ACTION_KEY = "expert_action"
EPISODE_KEY = "episode_index"
# Zero-shot variants (the paper's Table 5); receptacle swaps apply to pick-and-place tasks.
VARIANTS: tuple[str, ...] = ("bowl", "cup", "drawer", "light", "unseen_region")
_SURFACE_GEOMS = {
    "wall": ("wall_n", "wall_s", "wall_e", "wall_w"),
    "floor": ("floor",),
    "table": ("table_top", "table_leg0", "table_leg1", "table_leg2", "table_leg3"),
}


def episode_seed_of(seed: int, index: int) -> int:
    """The layout seed of episode ``index`` of the stream seeded with ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, np.uint64)[0] >> 2)


class TabletopEnv(EnvBase):
    """A tabletop task with a floating parallel-jaw gripper and one RGB-D camera.

    Args:
        level: randomization level, ``"L0"``, ``"L1"`` or ``"L2"`` (see
            :mod:`dipole_trl.envs.randomization`).
        split: ``"iid"`` (training pools) or ``"ood"`` (held-out pools).

    Keyword Args:
        image_size: the side of the square RGB-D images, pixels.
        seed: seeds the episode stream (``None``: from entropy); also ``set_seed``.
        variant: a zero-shot variant from ``VARIANTS`` or ``None``.
        render: ``False`` drops the camera entries (fast privileged rollouts).
        expert: ``True`` adds the scripted expert's next action as ``"expert_action"``
            and the episode's index as ``"episode_index"`` (int64 [1]).
        episode_offset: index of the first episode; episode ``k`` of this env has index
            ``episode_offset + k * episode_stride`` and its layout follows from
            ``(seed, index)`` alone, so parallel workers and resumed runs can split one
            seeded stream of episodes without overlap.
        episode_stride: see ``episode_offset``.
        end_on_success: ``True`` ends the episode at its first success
            (``terminated``); ``False`` plays every episode to ``MAX_STEPS`` and latches
            ``success`` once reached, so that a batch of envs resets in lockstep (the
            evaluation's choice: a policy's chunks then stay aligned across the batch).
        device: the torch device of the tensordicts.

    Raises:
        ValueError: unknown level, split or variant (the message lists the valid ones).
    """

    TASK: str = ""
    MAX_STEPS: int = 100
    SUBSTEPS: int = 25
    CONTROL_DT: float = 0.05
    # The arm's speed limits per control step (0.8 m/s and 5 rad/s at 20 Hz); every
    # expert moves slower (at most 0.03 m and 0.2 rad a step).
    MAX_TRANSLATION: float = 0.04
    MAX_ROTATION: float = 0.25
    # Gripper start, world frame, metres above the table centre. The robot is not on the
    # table, so it does not turn with the table's yaw; it waits behind and above the
    # workspace, out of the way of the camera.
    HOME: tuple[float, float, float] = (0.0, 0.2, 0.42)
    # Placement of the task's main object (split by cell) and the zero-shot unseen region.
    PLACEMENT: CellPool | None = None
    UNSEEN: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    # Zero-shot receptacle swaps this task accepts (pick-and-place tasks set them).
    RECEPTACLE_VARIANTS: tuple[str, ...] = ()
    # World-frame crop of the point cloud: the air above the table top, 5 mm up, as DP3
    # crops its clouds. With the table in, ~90 % of the points lay on the bare table
    # top and ~50 of 512 on the objects and the hand.
    WORKSPACE: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (-TABLE_HALF, -TABLE_HALF, TABLE_HEIGHT + 0.005),
        (TABLE_HALF, TABLE_HALF, TABLE_HEIGHT + 0.45),
    )

    def __init__(
        self,
        level: str = "L0",
        split: str = "iid",
        *,
        image_size: int = 256,
        seed: int | None = None,
        variant: str | None = None,
        render: bool = True,
        expert: bool = False,
        episode_offset: int = 0,
        episode_stride: int = 1,
        end_on_success: bool = True,
        device: str | torch.device = "cpu",
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        if episode_offset < 0 or episode_stride < 1:
            raise ValueError(
                f"episode_offset / episode_stride: got {episode_offset} / {episode_stride}, "
                "expected an offset >= 0 and a stride >= 1"
            )
        self.episode_offset, self.episode_stride = int(episode_offset), int(episode_stride)
        self.end_on_success = bool(end_on_success)
        self._succeeded = False
        self.level, self.split = check_level(level), check_split(split)
        if variant is not None:
            allowed = (
                tuple(v for v in VARIANTS if v not in ("bowl", "cup", "drawer"))
                + self.RECEPTACLE_VARIANTS
            )
            if variant not in allowed:
                raise ValueError(
                    f"unknown variant {variant!r} for {self.TASK}; valid variants are {list(allowed)}"
                )
        self.variant, self.image_size, self.render, self.expert = (
            variant,
            int(image_size),
            render,
            expert,
        )
        scene = SceneBuilder(self.TASK or type(self).__name__, offscreen=max(256, self.image_size))
        scene.add_room_and_table()
        scene.add_gripper()
        scene.add_camera()
        self._build_task(scene)
        self.model = mujoco.MjModel.from_xml_string(scene.to_xml())
        self.data = mujoco.MjData(self.model)
        self._ids()
        self.camera = (
            RgbdCamera(self.model, "front", self.image_size, self.image_size) if render else None
        )
        self._make_specs()
        self.table_yaw = 0.0
        self.appearance: Appearance | None = None
        self.camera_pose: CameraPose | None = None
        self._expert: WaypointExpert | None = None
        self._steps = 0
        self._set_seed(seed)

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

    def _make_specs(self) -> None:
        h = w = self.image_size
        obs = {PROPRIO_KEY[1]: Unbounded(shape=(9,), dtype=torch.float32, device=self.device)}
        if self.render:
            obs[RGB_KEY[1]] = Bounded(
                0, 255, shape=(3, h, w), dtype=torch.uint8, device=self.device
            )
            obs[DEPTH_KEY[1]] = Unbounded(shape=(h, w), dtype=torch.float32, device=self.device)
            obs[INTRINSICS_KEY[1]] = Unbounded(
                shape=(3, 3), dtype=torch.float32, device=self.device
            )
            obs[EXTRINSICS_KEY[1]] = Unbounded(
                shape=(4, 4), dtype=torch.float32, device=self.device
            )
        spec = {RGB_KEY[0]: Composite(obs, device=self.device)}
        if self.expert:
            spec[EXPERT_ACTION_KEY] = Unbounded(shape=(9,), dtype=torch.float32, device=self.device)
            spec[EPISODE_KEY] = Unbounded(shape=(1,), dtype=torch.int64, device=self.device)
        self.observation_spec = Composite(spec, device=self.device)
        low = torch.tensor(
            [-TABLE_HALF - 0.1, -TABLE_HALF - 0.1, TABLE_HEIGHT - 0.05, -1, -1, -1, -1, 0, 0]
        )
        high = torch.tensor(
            [
                TABLE_HALF + 0.1,
                TABLE_HALF + 0.1,
                TABLE_HEIGHT + 0.6,
                1,
                1,
                1,
                1,
                FINGER_MAX,
                FINGER_MAX,
            ]
        )
        self.action_spec = Bounded(low, high, shape=(9,), dtype=torch.float32, device=self.device)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=self.device)
        flag = lambda: Categorical(2, shape=(1,), dtype=torch.bool, device=self.device)  # noqa: E731
        self.done_spec = Composite(
            done=flag(), terminated=flag(), truncated=flag(), success=flag(), device=self.device
        )

    # ------------------------------------------------------------------ frames
    def table_to_world(self, p) -> np.ndarray:
        """A table-frame point (metres) in the world frame."""
        c, s = math.cos(self.table_yaw), math.sin(self.table_yaw)
        x, y, z = p
        return np.array([c * x - s * y, s * x + c * y, TABLE_HEIGHT + z])

    def world_to_table(self, p) -> np.ndarray:
        c, s = math.cos(self.table_yaw), math.sin(self.table_yaw)
        x, y, z = p
        return np.array([c * x + s * y, -s * x + c * y, z - TABLE_HEIGHT])

    def set_free_body(self, body: str, pos_table, yaw_table: float = 0.0) -> None:
        """Puts a free-jointed body at a table-frame position and yaw, at rest."""
        b = self.body_id(body)
        adr = self.model.jnt_qposadr[self.model.body_jntadr[b]]
        self.data.qpos[adr : adr + 3] = self.table_to_world(pos_table)
        self.data.qpos[adr + 3 : adr + 7] = yaw_quat(self.table_yaw + yaw_table)
        dof = self.model.jnt_dofadr[self.model.body_jntadr[b]]
        self.data.qvel[dof : dof + 6] = 0.0

    def set_static_body(self, body: str, pos_table, yaw_table: float = 0.0) -> None:
        """Moves a joint-less body (a fixture) to a table-frame position and yaw."""
        b = self.body_id(body)
        self.model.body_pos[b] = self.table_to_world(pos_table)
        self.model.body_quat[b] = yaw_quat(self.table_yaw + yaw_table)

    def body_pose_table(self, body: str) -> tuple[np.ndarray, float]:
        """A body's position (table frame) and yaw relative to the table."""
        b = self.body_id(body)
        q = self.data.xquat[b]
        yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
        return self.world_to_table(self.data.xpos[b]), math.remainder(
            yaw - self.table_yaw, 2 * math.pi
        )

    def waypoint(self, p_table, yaw_table: float, fingers: float, **kwargs) -> Waypoint:
        """A :class:`Waypoint` from a table-frame position and yaw."""
        return Waypoint(self.table_to_world(p_table), self.table_yaw + yaw_table, fingers, **kwargs)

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

    def _home_gripper(self) -> None:
        home = np.array([self.HOME[0], self.HOME[1], TABLE_HEIGHT + self.HOME[2]])
        quat = yaw_quat(0.0)
        self.data.mocap_pos[self._mocap] = home
        self.data.mocap_quat[self._mocap] = quat
        self.data.qpos[self._hand_qpos : self._hand_qpos + 3] = home
        self.data.qpos[self._hand_qpos + 3 : self._hand_qpos + 7] = quat
        for adr in self._fingers_qpos:
            self.data.qpos[adr] = FINGER_MAX
        self.data.ctrl[:] = FINGER_MAX

    def reset_state(self, episode_seed: int | None = None) -> None:
        """Starts a new episode in the physics (no observation); retries interpenetrating layouts.

        Raises:
            RuntimeError: no layout without interpenetration was found in 50 tries.
        """
        if episode_seed is None:
            self.episode_index = self.episode_offset + self._episodes * self.episode_stride
            self._episodes += 1
            episode_seed = episode_seed_of(self._seed, self.episode_index)
        else:
            self.episode_index = -1
        self.episode_seed = episode_seed
        rng = np.random.default_rng(episode_seed)
        mujoco.mj_resetData(self.model, self.data)
        self._apply_scene(rng)
        region = "unseen" if self.variant == "unseen_region" else self.split
        for _ in range(50):
            self._home_gripper()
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
        self._succeeded = False
        self._cycle_light()
        mujoco.mj_forward(self.model, self.data)
        if self.expert:
            self._expert = WaypointExpert(
                self._expert_plan(),
                self.data.mocap_pos[self._mocap].copy(),
                0.0,  # the hand's home yaw (world frame): the expert turns from there
                FINGER_MAX,
            )

    def step_state(self, action) -> tuple[bool, bool]:
        """Applies one 9-d action for a control step; returns ``(success, truncated)``."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (9,):
            raise ValueError(f"action: got shape {list(np.shape(action))}, expected [9]")
        low, high = (
            self.action_spec.space.low.cpu().numpy(),
            self.action_spec.space.high.cpu().numpy(),
        )
        a = np.clip(a, low, high)
        quat = a[3:7]
        norm = np.linalg.norm(quat)
        quat = quat / norm if norm > 1e-6 else np.array([1.0, 0, 0, 0])
        pos, quat = self._rate_limited(a[:3], quat)
        self.data.mocap_pos[self._mocap] = pos
        self.data.mocap_quat[self._mocap] = quat
        self.data.ctrl[:2] = a[7:9]
        mujoco.mj_step(self.model, self.data, nstep=self.SUBSTEPS)
        self._steps += 1
        self._cycle_light()
        mujoco.mj_forward(self.model, self.data)
        return bool(self._is_success()), self._steps >= self.MAX_STEPS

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
        return self._expert.act(self.data.xpos[self._hand].copy())

    # ------------------------------------------------------------------ TorchRL
    def _observe(self) -> dict:
        obs = {PROPRIO_KEY: torch.from_numpy(self.proprio())}
        if self.render:
            rgb, depth = self.camera.render(self.data)
            obs[RGB_KEY] = torch.from_numpy(rgb).permute(2, 0, 1).contiguous()
            obs[DEPTH_KEY] = torch.from_numpy(depth)
            obs[INTRINSICS_KEY] = torch.from_numpy(self.camera.intrinsics())
            obs[EXTRINSICS_KEY] = torch.from_numpy(self.camera.extrinsics(self.data))
        if self.expert:
            obs[EXPERT_ACTION_KEY] = torch.from_numpy(self.expert_action())
            obs[EPISODE_KEY] = torch.tensor([self.episode_index], dtype=torch.int64)
        return obs

    def _flags(self, success: bool, truncated: bool) -> dict:
        t = lambda v: torch.tensor([v], dtype=torch.bool)  # noqa: E731
        if not self.end_on_success:  # success latches; only the time limit ends the episode
            self._succeeded |= success
            return {
                "done": t(truncated),
                "terminated": t(False),
                "truncated": t(truncated),
                "success": t(self._succeeded),
            }
        return {
            "done": t(success or truncated),
            "terminated": t(success),
            "truncated": t(truncated and not success),
            "success": t(success),
        }

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self.reset_state()
        out = self._observe()
        out.update(self._flags(False, False))
        return TensorDict(out, batch_size=[], device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        success, truncated = self.step_state(tensordict.get("action").detach().cpu().numpy())
        out = self._observe()
        out.update(self._flags(success, truncated))
        out["reward"] = torch.tensor([float(success)], dtype=torch.float32)
        return TensorDict(out, batch_size=[], device=self.device)

    def _set_seed(self, seed: int | None) -> int | None:
        """Restarts the episode stream: episode ``k`` gets ``episode_seed_of(seed, index_k)``."""
        self._seed = int(np.random.SeedSequence().entropy % 2**62) if seed is None else int(seed)
        self._episodes = 0
        return seed

    def close(self, *, raise_if_closed: bool = True) -> None:
        if getattr(self, "camera", None) is not None:
            self.camera.close()
            self.camera = None
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(task={self.TASK!r}, level={self.level!r}, split={self.split!r}, "
            f"image_size={self.image_size}, variant={self.variant!r})"
        )
