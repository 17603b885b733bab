"""One RGB-D camera: a single offscreen render pass gives the colour and the metric depth.

``mujoco.Renderer`` renders colour and depth in two passes; reading both buffers of one
pass halves the cost, and is exact only without multisampling (the scene sets
``<quality offsamples="0"/>``). Conventions (MuJoCo's, verified in FACTS to 0.3 mm)::

    depth  metres along the optical axis, float32 [H, W]
    K      [[f, 0, cx], [0, f, cy], [0, 0, 1]], f = (H / 2) / tan(fovy / 2) (fovy is
           vertical), cx = (W - 1) / 2, cy = (H - 1) / 2
    pose   camera-to-world [4, 4]; the camera looks along its -z axis with y up, so a
           pixel (u, v) at depth d is p_cam = ((u - cx) d / f, -(v - cy) d / f, -d)
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

__all__ = ["RgbdCamera", "look_at_quat", "intrinsics_matrix"]


def intrinsics_matrix(height: int, width: int, fovy_deg: float) -> np.ndarray:
    """Pinhole matrix K (float32 [3, 3]) of a MuJoCo camera with vertical field of view ``fovy_deg``."""
    f = (height / 2) / math.tan(math.radians(fovy_deg) / 2)
    return np.array(
        [[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]], dtype=np.float32
    )


def look_at_quat(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MuJoCo camera quaternion ``(w, x, y, z)`` looking from ``eye`` at ``target`` with world z up."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    if np.linalg.norm(right) < 1e-6:
        raise ValueError(
            f"camera at {eye} looks straight along z at {target}; the up vector is undefined"
        )
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    mat = np.stack([right, up, -forward], axis=1)  # columns: camera x, y, z in world
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


class RgbdCamera:
    """Renders one named camera of a model, RGB and depth from the same pass.

    Args:
        model: the compiled model (its ``offwidth``/``offheight`` must cover the image).
        camera: the camera's name.
        height: image height in pixels.
        width: image width in pixels.

    Keyword Args:
        shadows: render shadows (MetaWorld's 4096 px shadow maps cost ~100 ms a frame on
            software EGL: its core turns them off).
        reflections: render reflections.
        geom_groups: the geom groups drawn (default MuJoCo's: 0, 1 and 2); robosuite
            scenes keep their collision geoms in group 0 and draw groups 1 and 2 only.

    Raises:
        ValueError: the camera is unknown or the image is larger than the offscreen buffer.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str,
        height: int,
        width: int,
        *,
        shadows: bool = True,
        reflections: bool = True,
        geom_groups: tuple[int, ...] | None = None,
    ) -> None:
        self.camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self.camera_id < 0:
            names = [model.camera(i).name for i in range(model.ncam)]
            raise ValueError(f"unknown camera {camera!r}; the model has {names}")
        off = (model.vis.global_.offwidth, model.vis.global_.offheight)
        if width > off[0] or height > off[1]:
            raise ValueError(
                f"image {height}x{width} exceeds the offscreen buffer {off[1]}x{off[0]}"
            )
        self.model, self.height, self.width = model, height, width
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = reflections
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._option = mujoco.MjvOption()
        if geom_groups is not None:
            self._option.geomgroup[:] = [int(g in geom_groups) for g in range(len(self._option.geomgroup))]
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self.camera_id
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._depth = np.empty((height, width), dtype=np.float32)
        extent = model.stat.extent
        self._near = model.vis.map.znear * extent
        self._far = model.vis.map.zfar * extent

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 [H, W, 3] and metric depth float32 [H, W] of the current state."""
        self._gl.make_current()
        mujoco.mjv_updateScene(
            self.model, data, self._option, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._rect, self._context)
        rgb = np.flipud(self._rgb).copy()
        z = np.flipud(self._depth)
        # OpenGL's depth buffer holds a non-linear value in [0, 1]; undo the projection.
        depth = self._near / (1.0 - z * (1.0 - self._near / self._far))
        return rgb, depth.astype(np.float32)

    def intrinsics(self) -> np.ndarray:
        """K, float32 [3, 3], from the camera's current field of view."""
        return intrinsics_matrix(
            self.height, self.width, float(self.model.cam_fovy[self.camera_id])
        )

    def extrinsics(self, data: mujoco.MjData) -> np.ndarray:
        """Camera-to-world transform, float32 [4, 4] (needs ``mj_forward`` after pose edits)."""
        pose = np.eye(4, dtype=np.float32)
        pose[:3, :3] = data.cam_xmat[self.camera_id].reshape(3, 3)
        pose[:3, 3] = data.cam_xpos[self.camera_id]
        return pose

    def close(self) -> None:
        """Frees the GL resources (idempotent)."""
        if getattr(self, "_context", None) is not None:
            self._gl.make_current()
            self._context.free()
            self._context = None
            self._gl.free()

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order varies
        try:
            self.close()
        except Exception:
            pass
