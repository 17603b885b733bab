"""L1's materials and L2's camera, drawn into a MuJoCo model: what the MetaWorld and LIBERO
cores share (the tabletop builds its own scene and draws these in :mod:`~dipole_trl.envs.mjcf`).

Both draw from the tabletop's pools (:data:`~dipole_trl.envs.randomization.APPEARANCE_POOLS`)
and from their own texture and camera pools, in one fixed order per episode, so that an
episode's seed decides them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from dipole_trl.envs.camera import look_at_quat
from dipole_trl.envs.randomization import APPEARANCE_POOLS, Pool, jitter_colour

__all__ = ["apply_materials", "sample_camera_around"]


def apply_materials(
    model: mujoco.MjModel,
    surfaces: Mapping[str, str],
    textures: Pool,
    rng: np.random.Generator,
    split: str,
    *,
    object_materials: Sequence[int] = (),
    object_geoms: Sequence[int] = (),
) -> None:
    """Draws each surface's texture, tint and specular reflectance, then jitters the colour
    of the objects' materials and untextured geoms within their class.

    Args:
        model: edited in place.
        surfaces: ``{surface: material name}`` (``"floor"``, ``"wall"``, ``"table"``); a
            material the model lacks is skipped.
        textures: the pool of texture names a surface may wear (``None``: untextured).
        rng, split: the episode's generator and split.

    Keyword Args:
        object_materials, object_geoms: ids whose colour is jittered.
    """
    for surface, material in surfaces.items():
        mat = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, material)
        if mat < 0:
            continue
        texture = textures.sample(rng, split)
        tint = APPEARANCE_POOLS[f"{surface}_tint"].sample(rng, split)
        specular = APPEARANCE_POOLS[f"{surface}_specular"].sample(rng, split)
        tex = -1 if texture is None else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, texture)
        model.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex
        model.mat_rgba[mat] = (*tint, 1.0)
        model.mat_specular[mat] = specular
    jitter = APPEARANCE_POOLS["object_jitter"]
    for mat in object_materials:
        rgba = model.mat_rgba[mat]
        model.mat_rgba[mat] = (*jitter_colour(rgba[:3], jitter.sample(rng, split))[:3], rgba[3])
    for g in object_geoms:
        rgba = model.geom_rgba[g]
        model.geom_rgba[g] = (*jitter_colour(rgba[:3], jitter.sample(rng, split))[:3], rgba[3])


def sample_camera_around(
    eye: np.ndarray,
    target: np.ndarray,
    pools: Mapping[str, object],
    rng: np.random.Generator,
    split: str,
) -> tuple[np.ndarray, np.ndarray, float]:
    """L2: ``(eye, quaternion, fovy)`` of a camera moved around its default ``eye`` looking
    at ``target``: an eye offset (``pools["eye_xy"]``, ``["eye_z"]``), a look-at offset
    (``["target"]``) and a field of view (``["fovy"]``), all of ``split``."""
    dx, dy = pools["eye_xy"].sample(rng, split)
    eye = np.asarray(eye, float) + np.array([dx, dy, pools["eye_z"].sample(rng, split)])
    tx, ty = pools["target"].sample(rng, split)
    target = np.asarray(target, float) + np.array([tx, ty, 0.0])
    return eye, look_at_quat(eye, target), float(pools["fovy"].sample(rng, split))
