"""The MetaWorld suite's simulator core: a MetaWorld v3 task behind the Simulator protocol.

:class:`MetaWorldSim` drives MetaWorld's own environment (its Sawyer, scenes, reward-free
success test ``info["success"]`` and scripted policy), and replaces three things:

* **placement**: MetaWorld draws objects and goals uniformly from the task's reset box
  (or replays 50 frozen variations); here the draw comes from a seeded
  :class:`~dipole_trl.envs.randomization.CellPool` of that box, split IID / OOD
  (:mod:`dipole_trl.envs.metaworld.levels`), so episode ``k`` of a seed is reproducible;
* **camera and rendering**: DP3's ``corner2`` placement, rendered by our
  :class:`~dipole_trl.envs.camera.RgbdCamera` (RGB and metric depth from one pass) with
  shadows, reflections and multisampling off: the scenes' 4096 px shadow maps and 4x
  multisampling render at ~4 frames/s at 128 x 128 on software EGL. MetaWorld's
  ``corner*`` cameras are upside down (their images come out rotated by 180 degrees):
  the camera is turned 180 degrees about its optical axis in the model, which rotates the
  image (it does not mirror it), and the intrinsics / extrinsics describe that image;
* **levels**: materials (L1) and the camera pose (L2) drawn per episode.

Action (4, in [-1, 1]): end-effector position delta (x 1 cm per step) and gripper effort
(-1 open, 1 closed); 80 Hz control (5 physics steps of 2.5 ms). Proprio (9, DP3's
``agent_pos`` layout): hand position (3), right and left finger pad positions (3 + 3).
Episodes last 200 steps (DP3's MetaWorld episode length).
"""

from __future__ import annotations

import functools
import warnings

import mujoco
import numpy as np

from dipole_trl.envs.appearance import apply_materials, sample_camera_around
from dipole_trl.envs.camera import RgbdCamera
from dipole_trl.envs.core import SimulatorBase, check_finite_action
from dipole_trl.envs.metaworld.compat import require_metaworld
from dipole_trl.envs.metaworld.levels import (
    CAMERA_EYE,
    CAMERA_POOLS,
    SURFACE_TEXTURES,
    TEXTURE_POOL,
    placement_pool,
)

__all__ = ["MetaWorldSim", "metaworld_task_names", "metaworld_task_class"]

_PREFIX = "metaworld/"
_SCENE_BODIES = ("world", "tablelink", "RetainingWall")
# MuJoCo's warnings that it found the state non-finite or exploding and reset it.
_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADCTRL,
)


class MetaWorldSim(SimulatorBase):
    """A MetaWorld v3 task (``TASK = "metaworld/<name>"``) as a simulator core.

    The constructor is :class:`~dipole_trl.envs.core.SimulatorBase`'s; this class wraps
    MetaWorld's environment (:meth:`_build`) and accepts no variant.

    Args:
        level: ``"L0"``, ``"L1"`` or ``"L2"`` (see :mod:`dipole_trl.envs.metaworld.levels`).
        split: ``"iid"`` or ``"ood"``.

    Keyword Args:
        image_size: side of the square RGB-D frames (DP3: 128).
        variant: must be ``None``: MetaWorld has no zero-shot variants here.
        render: ``False`` builds no camera.
        expert: ``True`` builds the task's scripted policy (:meth:`expert_action`).

    Raises:
        ValueError: unknown level or split, or a variant.
        ImportError: the ``metaworld`` extra is missing (the message says how to install it).

    Examples:
        >>> from dipole_trl.envs.metaworld import metaworld_task_class
        >>> sim = metaworld_task_class("metaworld/box-close")("L0", image_size=32, expert=True)
        >>> sim.reset(episode_seed=0)
        >>> sim.observe()["depth"].shape, sim.expert_action().shape
        ((32, 32), (4,))
        >>> sim.close()
    """

    TASK: str = ""
    ENV_NAME: str = ""
    MAX_STEPS: int = 200
    IMAGE_SIZE: int = 128  # DP3's MetaWorld frames
    CONTROL_DT: float = 0.0125
    CAMERA: str = "corner2"
    # The air above MetaWorld's table top (z = 0), inside its retaining walls.
    WORKSPACE = ((-0.68, 0.22, 0.005), (0.68, 0.98, 0.6))
    # 2: held-out placements are a band of the reset box (not interleaved cells), ordered
    # camera pools hold out their extremes; observations carry the point colours.
    BENCHMARK_VERSION: int = 2
    ACTION_DOC = "ee position delta xyz (3, 1 cm per unit), gripper effort (1); in [-1, 1]"
    PROPRIO_DOC = "hand position (3), right finger pad (3), left finger pad (3); world frame"
    CAMERA_DOC = (
        "MetaWorld corner2 at DP3's position, turned 180 degrees about its axis; OpenGL axes; "
        "intrinsics and camera-to-world extrinsics per step"
    )
    #: sizes of the action and proprioception vectors (ACTION_DOC, PROPRIO_DOC)
    action_dim = 4
    proprio_dim = 9

    def _check_variant(self, variant: str | None) -> None:
        if variant is not None:
            raise ValueError(
                f"variant: got {variant!r} for {self.TASK}; MetaWorld tasks have no "
                "zero-shot variants, expected None"
            )

    def _build(self) -> None:
        metaworld = require_metaworld()
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE as envs

        self.action_low = np.full(4, -1.0, np.float32)
        self.action_high = np.full(4, 1.0, np.float32)
        # seed=0: MetaWorld's constructor then restores numpy's global RNG after its reset
        self.env = envs[f"{self.ENV_NAME}-goal-observable"](seed=0)
        self.env._freeze_rand_vec = False
        self.env._get_state_rand_vec = self._draw_placement  # our seeded, split draw
        space = self.env._random_reset_space
        self.placement = placement_pool(self.ENV_NAME, space.low, space.high)
        self.policy = metaworld.policies.ENV_POLICY_MAP[self.ENV_NAME]() if self.expert else None
        self.model, self.data = self.env.model, self.env.data
        m = self.model
        self._cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, self.CAMERA)
        # 180 degrees about the camera's own z (optical) axis: (w, x, y, z) = (0, 0, 0, 1)
        turned = np.zeros(4)
        mujoco.mju_mulQuat(turned, m.cam_quat[self._cam].copy(), np.array([0.0, 0.0, 0.0, 1.0]))
        self._camera_default = (np.asarray(CAMERA_EYE, float), turned, float(m.cam_fovy[self._cam]))
        self._defaults = {
            name: getattr(m, name).copy()
            for name in ("geom_rgba", "mat_rgba", "mat_specular", "mat_texid")
        }
        self._object_materials, self._object_geoms = self._objects()
        self.camera = None
        if self.render:
            m.vis.quality.offsamples = 0  # one pass gives RGB and exact depth (no MSAA)
            m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), self.image_size)
            m.vis.global_.offheight = max(int(m.vis.global_.offheight), self.image_size)
            self.camera = RgbdCamera(
                m, self.CAMERA, self.image_size, self.image_size, shadows=False, reflections=False
            )
        self._rng = np.random.default_rng(0)
        self._obs: np.ndarray | None = None
        self.camera_pose: tuple[np.ndarray, np.ndarray, float] = self._camera_default

    # ------------------------------------------------------------------ scene
    def _objects(self) -> tuple[list[int], list[int]]:
        """Materials worn only by task objects, and the objects' untextured visible geoms."""
        m = self.model
        robot = {m.body("base").id, m.body("mocap").id}
        scene = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in _SCENE_BODIES} - {-1}

        def root(b: int) -> int:
            while m.body_parentid[b] != 0:
                b = m.body_parentid[b]
            return b

        is_object = [root(int(m.geom_bodyid[g])) not in robot | scene for g in range(m.ngeom)]
        is_object = [o and m.geom_bodyid[g] != 0 for g, o in enumerate(is_object)]
        used_elsewhere = {int(m.geom_matid[g]) for g in range(m.ngeom) if not is_object[g]}
        materials = sorted(
            {int(m.geom_matid[g]) for g in range(m.ngeom) if is_object[g]} - used_elsewhere - {-1}
        )
        geoms = [
            g
            for g in range(m.ngeom)
            if is_object[g] and m.geom_matid[g] < 0 and m.geom_rgba[g, 3] > 0
        ]
        return materials, geoms

    def _apply_materials(self, rng: np.random.Generator) -> None:
        apply_materials(
            self.model, SURFACE_TEXTURES, TEXTURE_POOL, rng, self.split,
            object_materials=self._object_materials, object_geoms=self._object_geoms,
        )  # fmt: skip

    def _sample_camera(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        """L2: an eye offset, a look-at offset and a field of view of the split."""
        eye0, quat0, _ = self._camera_default
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat0)
        forward = -rot.reshape(3, 3)[:, 2]
        target0 = eye0 + forward * (eye0[0] / -forward[0])  # the axis above the table centre
        return sample_camera_around(eye0, target0, CAMERA_POOLS, rng, self.split)

    def _draw_placement(self) -> np.ndarray:
        """Replaces MetaWorld's ``_get_state_rand_vec``: a draw of the split's cells.

        Tasks redraw until objects and goals are far enough apart; a split whose cells
        never allow that would loop forever, so the draws are counted.
        """
        self._draws += 1
        if self._draws > 1000:
            raise RuntimeError(
                f"{self.TASK} {self.split}: 1000 placement draws were all rejected by the task"
            )
        vec = self.placement.sample(self._rng, self.split)
        self.env._last_rand_vec = vec
        return vec

    # ------------------------------------------------------------------ protocol
    def reset(self, episode_seed: int, episode: tuple[int, int] | None = None) -> None:
        """Lays out the episode of ``episode_seed`` (materials, camera, placement)."""
        self.episode_seed = int(episode_seed)
        rng = np.random.default_rng(self.episode_seed)
        m = self.model
        for name, value in self._defaults.items():
            getattr(m, name)[:] = value
        if self.level != "L0":
            self._apply_materials(rng)
        self.camera_pose = self._sample_camera(rng) if self.level == "L2" else self._camera_default
        eye, quat, fovy = self.camera_pose
        m.cam_pos[self._cam], m.cam_quat[self._cam], m.cam_fovy[self._cam] = eye, quat, fovy
        self._rng, self._draws = rng, 0
        self._obs, _ = self.env.reset()
        mujoco.mj_forward(m, self.data)
        self.unstable = False

    def step(self, action: np.ndarray) -> bool:
        """One control step of a 4-d action (clipped to [-1, 1]); returns MetaWorld's success."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (4,):
            raise ValueError(f"action: got shape {list(np.shape(action))}, expected [4]")
        check_finite_action(a)  # never handed to MuJoCo, which would reset the state
        a = np.clip(a, self.action_low, self.action_high).astype(np.float32)
        self._obs, _, _, _, info = self.env.step(a)
        # MuJoCo resets an unstable simulation itself (and warns); the episode is lost
        self.unstable |= any(self.data.warning[w].number > 0 for w in _INSTABILITY_WARNINGS)
        return bool(info["success"]) and not self.unstable

    def proprio(self) -> np.ndarray:
        """Hand position, right and left finger pad positions: float32 [9]."""
        env = self.env
        pads = [env._get_site_pos(s) for s in ("rightEndEffector", "leftEndEffector")]
        return np.concatenate([env.get_endeff_pos(), *pads]).astype(np.float32)

    def observe(self) -> dict[str, np.ndarray]:
        """``proprio`` and, with a camera, ``rgb`` [H, W, 3], ``depth`` [H, W] (metres),
        ``intrinsics`` [3, 3], ``extrinsics`` [4, 4] camera-to-world."""
        obs = {"proprio": self.proprio()}
        if self.camera is not None:
            obs["rgb"], obs["depth"] = self.camera.render(self.data)
            obs["intrinsics"] = self.camera.intrinsics()
            obs["extrinsics"] = self.camera.extrinsics(self.data)
        return obs

    def expert_action(self) -> np.ndarray:
        """MetaWorld's scripted policy on the current state, clipped to [-1, 1]: float32 [4]."""
        if self.policy is None:
            raise RuntimeError(f"{self.TASK} was built with expert=False; pass expert=True")
        with warnings.catch_warnings():  # MetaWorld's own gains; the env clips them anyway
            warnings.filterwarnings("ignore", message="Constant", category=UserWarning)
            action = self.policy.get_action(self._obs)
        return np.clip(action, self.action_low, self.action_high).astype(np.float32)

    def close(self) -> None:
        """Frees the renderer (idempotent)."""
        if self.camera is not None:
            self.camera.close()
            self.camera = None


def metaworld_task_names() -> list[str]:
    """Every MetaWorld v3 task as ``"metaworld/<name>"``, sorted (needs the extra)."""
    require_metaworld()
    from metaworld.env_dict import ENV_CLS_MAP

    return sorted(_PREFIX + name.removesuffix("-v3") for name in ENV_CLS_MAP)


@functools.cache
def metaworld_task_class(task: str) -> type[MetaWorldSim]:
    """The simulator class of ``"metaworld/<name>"``; raises ``ValueError`` listing the valid ones."""
    names = metaworld_task_names()
    if task not in names:
        raise ValueError(f"unknown MetaWorld task {task!r}; valid tasks are {names}")
    short = task.removeprefix(_PREFIX)
    camel = "".join(part.capitalize() for part in short.split("-"))
    return type(
        f"MetaWorld{camel}",
        (MetaWorldSim,),
        {"TASK": task, "ENV_NAME": f"{short}-v3", "__module__": __name__},
    )
