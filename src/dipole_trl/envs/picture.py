"""The picture of the benchmark: every task at L0 / L1 / L2, IID and OOD, in one grid.

Usage::

    python -m dipole_trl.envs.picture --out docs/benchmark_grid.png [--image-size 160] [--seed 0]

Rows are the six tasks; columns the six level x split settings. Each cell is the first
RGB frame of the episode seeded by ``--seed`` + the row index (as a policy sees it, from the task's
camera), so the grid shows what each level randomizes: materials and the table's yaw
from L1 on, the camera from L2 on, and held-out values in the OOD columns.
"""

from __future__ import annotations

import argparse
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from dipole_trl.envs.make import TASKS, make_base_env  # noqa: E402
from dipole_trl.envs.randomization import LEVELS, SPLITS  # noqa: E402

__all__ = ["frames", "grid", "main"]


def frames(
    image_size: int = 160, seed: int = 0, tasks=None
) -> dict[tuple[str, str, str], np.ndarray]:
    """First frames ``uint8 [H, W, 3]`` keyed by ``(task, level, split)``."""
    out = {}
    tasks = sorted(TASKS) if tasks is None else tasks
    combos = [(t, lv, s) for t in tasks for lv in LEVELS for s in SPLITS]
    for task, level, split in tqdm(combos, desc="frames"):
        # one seed per task, so the rows show different draws of the same pools
        env = make_base_env(
            task, level, split, image_size=image_size, seed=seed + tasks.index(task)
        )
        env.reset_state()
        rgb, _ = env.camera.render(env.data)
        out[task, level, split] = rgb
        env.close()
    return out


def grid(images: dict[tuple[str, str, str], np.ndarray], path: str) -> None:
    """Writes the labelled grid of :func:`frames` to ``path``."""
    tasks = list(dict.fromkeys(k[0] for k in images))
    cols = [(lv, s) for lv in LEVELS for s in SPLITS]
    fig, axes = plt.subplots(
        len(tasks), len(cols), figsize=(1.6 * len(cols), 1.6 * len(tasks)), squeeze=False
    )
    for i, task in enumerate(tasks):
        for j, (level, split) in enumerate(cols):
            ax = axes[i, j]
            ax.imshow(images[task, level, split])
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(f"{level} {split.upper()}", fontsize=8)
            if j == 0:
                ax.set_ylabel(task, fontsize=8)
    fig.tight_layout(pad=0.2)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Image grid of every task x level x split.")
    parser.add_argument("--out", default="docs/benchmark_grid.png")
    parser.add_argument("--image-size", type=int, default=160)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    grid(frames(args.image_size, args.seed), args.out)
    sys.stdout.write(f"{args.out}: {os.path.getsize(args.out) / 1e6:.2f} MB\n")


if __name__ == "__main__":
    main()
