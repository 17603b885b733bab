"""How much of the target object a policy sees in LIBERO's agentview, per image size and points.

Usage::

    python -m dipole_trl.diagnostics.libero_view
    python -m dipole_trl.diagnostics.libero_view --tasks libero/alphabet_soup,libero/butter --states 5

For the first ``--states`` official init states of each task (L0 IID, after the settle
steps), every pixel of the agentview image at each ``--sizes`` side is traced by a MuJoCo
ray cast from the camera: the pixels whose ray first meets the target object (or the
basket) are counted. The point cloud of each ``--points`` count is made as the policy's
(back-projected depth, cropped to the workspace, farthest point sampling), and its points on
the target object are counted the same way. Prints a markdown table of the means (the one
in ``docs/libero.md``), then one JSON line.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence

import mujoco
import numpy as np
import torch

from dipole_trl.envs import make_env
from dipole_trl.envs.core import EVAL_STREAM_OFFSET
from dipole_trl.keys import EXTRINSICS_KEY, POINT_CLOUD_KEY

__all__ = ["count_view", "main"]

_GROUPS = np.array([0, 1, 1, 0, 0, 0], np.uint8)  # the geom groups the camera draws


def _root_bodies(model: mujoco.MjModel, root: int) -> set[int]:
    return {b for b in range(model.nbody) if _under(model, b, root)}


def _under(model: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0 and body != root:
        body = model.body_parentid[body]
    return body == root


def _hits(sim, eye: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The body each ray from ``eye`` meets first (-1: none)."""
    geom = np.zeros(1, np.int32)
    out = np.empty(len(directions), int)
    for i, d in enumerate(directions):
        mujoco.mj_ray(sim.model, sim.data, eye, d, _GROUPS, 1, -1, geom)
        out[i] = sim.model.geom_bodyid[geom[0]] if geom[0] >= 0 else -1
    return out


def count_view(task: str, sizes: Sequence[int], points: Sequence[int], states: int) -> dict:
    """Mean pixels (per size) and cloud points (per count) on the target and the basket."""
    pixels = {s: {"target": [], "basket": []} for s in sizes}
    cloud = {n: [] for n in points}
    for n in points:
        env = make_env(task, "L0", "iid", seed=EVAL_STREAM_OFFSET, image_size=128, num_points=n)
        sim = env.base_env.sim
        target = _root_bodies(sim.model, sim.model.body(f"{sim.target}_main").id)
        for _ in range(states):
            td = env.reset()
            eye = td[EXTRINSICS_KEY][:3, 3].numpy().astype(np.float64)
            p = td[POINT_CLOUD_KEY].numpy().astype(np.float64)
            d = (p - eye) / np.linalg.norm(p - eye, axis=1, keepdims=True)
            cloud[n].append(int(np.isin(_hits(sim, eye, d), list(target)).sum()))
        env.close()
    for size in sizes:
        env = make_env(task, "L0", "iid", seed=EVAL_STREAM_OFFSET, image_size=size, num_points=0)
        sim = env.base_env.sim
        target = _root_bodies(sim.model, sim.model.body(f"{sim.target}_main").id)
        basket = _root_bodies(sim.model, sim.model.body(f"{sim.container}_main").id)
        for _ in range(states):
            env.reset()
            obs = sim.observe()
            k, pose = obs["intrinsics"].astype(np.float64), obs["extrinsics"].astype(np.float64)
            v, u = np.mgrid[0:size, 0:size]
            cam = np.stack(
                [(u - k[0, 2]) / k[0, 0], -(v - k[1, 2]) / k[1, 1], -np.ones_like(u, float)], -1
            ).reshape(-1, 3)
            d = cam @ pose[:3, :3].T
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            body = _hits(sim, pose[:3, 3], d)
            pixels[size]["target"].append(int(np.isin(body, list(target)).sum()))
            pixels[size]["basket"].append(int(np.isin(body, list(basket)).sum()))
        env.close()
    return {
        "task": task,
        "states": states,
        "pixels": {s: {k: float(np.mean(v)) for k, v in c.items()} for s, c in pixels.items()},
        "cloud_points_on_target": {n: float(np.mean(v)) for n, v in cloud.items()},
    }


def main(argv: Sequence[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="libero/alphabet_soup,libero/tomato_sauce,libero/butter,libero/orange_juice")
    parser.add_argument("--sizes", default="64,96,128")
    parser.add_argument("--points", default="256,512,1024")
    parser.add_argument("--states", type=int, default=5, help="official init states per task")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    sizes = [int(s) for s in args.sizes.split(",")]
    points = [int(n) for n in args.points.split(",")]
    rows = [count_view(t, sizes, points, args.states) for t in args.tasks.split(",") if t]
    head = [f"target px @ {s}" for s in sizes] + [f"basket px @ {s}" for s in sizes]
    head += [f"target pts of {n}" for n in points]
    print("| task | " + " | ".join(head) + " |")
    print("|---|" + "---:|" * len(head))
    for r in rows:
        vals = [r["pixels"][s]["target"] for s in sizes] + [r["pixels"][s]["basket"] for s in sizes]
        vals += [r["cloud_points_on_target"][n] for n in points]
        print(f"| {r['task']} | " + " | ".join(f"{v:.0f}" for v in vals) + " |")
    print(json.dumps(rows))
    return rows


if __name__ == "__main__":
    main()
