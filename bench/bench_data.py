"""Benchmarks of the data path: FPS, depth -> point cloud, window sampling.

Usage::

    python bench/bench_data.py                # everything (~3-5 min on 2 CPU cores)
    python bench/bench_data.py --quick        # fewer repeats, smaller dataset
    python bench/bench_data.py --skip-train   # no policy training-step reference

Prints markdown tables; the figures in docs/performance.md ("Data and point clouds")
come from this script. FPS and point-cloud timings run on ONE core
(``torch.set_num_threads(1)``); window sampling runs with the threads given by
``--threads`` (prefetch uses background threads).
"""

from __future__ import annotations

import argparse
import math
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import fpsample
import numpy as np
import torch
from tensordict import TensorDict

from dipole_trl.data import DemonstrationWriter, load_demonstrations
from dipole_trl.keys import (
    ACTION_KEY,
    DEPTH_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    POINT_CLOUD_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)
from dipole_trl.transforms import (
    DepthToPointCloud,
    back_project,
    depth_to_point_cloud,
    fps_coverage,
)
from dipole_trl.transforms.fps import _fps_torch

# --------------------------------------------------------------------------- scene
WORKSPACE = ((-0.45, -0.45, -0.005), (0.45, 0.45, 0.5))
BOXES = [
    ((-0.1, -0.1, 0.0), (0.1, 0.12, 0.15)),
    ((0.15, 0.05, 0.0), (0.3, 0.2, 0.08)),
    ((-0.3, 0.2, 0.0), (-0.2, 0.35, 0.25)),
]


def _camera(h: int, w: int, fovy: float = 55.0):
    f = (h / 2) / math.tan(math.radians(fovy) / 2)
    k = torch.tensor([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]], dtype=torch.float64)
    eye, target = (
        torch.tensor([0.7, -0.6, 0.8], dtype=torch.float64),
        torch.zeros(3, dtype=torch.float64),
    )
    fwd = (target - eye) / (target - eye).norm()
    x = torch.linalg.cross(fwd, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    x = x / x.norm()
    y = torch.linalg.cross(x, fwd)
    e = torch.eye(4, dtype=torch.float64)
    e[:3, 0], e[:3, 1], e[:3, 2], e[:3, 3] = x, y, -fwd, eye
    return k, e


def _render(k, e, h, w):
    """Ray-traced depth of a table (z = 0) with three boxes, 2 mm sensor noise, 1% holes."""
    v, u = torch.meshgrid(
        torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij"
    )
    ray = (
        torch.stack([(u - k[0, 2]) / k[0, 0], -(v - k[1, 2]) / k[1, 1], -torch.ones_like(u)], -1)
        @ e[:3, :3].T
    )
    o = e[:3, 3]
    depth = (0 - o[2]) / ray[..., 2]
    depth = torch.where(depth > 0, depth, torch.inf)
    for lo, hi in BOXES:
        lo, hi = torch.tensor(lo, dtype=torch.float64), torch.tensor(hi, dtype=torch.float64)
        t1, t2 = (lo - o) / ray, (hi - o) / ray
        tn, tf = torch.minimum(t1, t2).amax(-1), torch.maximum(t1, t2).amin(-1)
        depth = torch.where((tn <= tf) & (tn > 0) & (tn < depth), tn, depth)
    g = torch.Generator().manual_seed(0)
    depth = depth + 0.002 * torch.randn(depth.shape, generator=g, dtype=torch.float64)
    depth[torch.rand(depth.shape, generator=g) < 0.01] = float("nan")
    return depth.float()


def _time(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3, min(times) * 1e3


# --------------------------------------------------------------------------- FPS
def bench_fps(args) -> None:
    torch.set_num_threads(1)
    h = w = 256
    n_out = 4096
    k, e = _camera(h, w)
    depth = _render(k, e, h, w)
    k, e = k.float(), e.float()
    pts = back_project(depth, k, e).reshape(-1, 3)
    lo, hi = torch.tensor(WORKSPACE[0]), torch.tensor(WORKSPACE[1])
    keep = torch.isfinite(pts).all(-1) & ((pts >= lo) & (pts <= hi)).all(-1)
    cloud = pts[keep].contiguous()
    arr = cloud.numpy()
    r = args.repeats
    print(f"\n### FPS: one 256 x 256 frame -> {n_out} points, one core\n")
    print(
        f"Cropped cloud: {cloud.shape[0]:,} of {h * w:,} pixels (table + 3 boxes, 1% holes, 2 mm noise).\n"
    )
    rows = []
    exact_idx = torch.from_numpy(fpsample.fps_sampling(arr, n_out, start_idx=0).astype(np.int64))
    exact_cov = fps_coverage(cloud, cloud[exact_idx])
    for hh in (5, 6, 7, 9):
        med, best = _time(
            lambda hh=hh: fpsample.bucket_fps_kdline_sampling(arr, n_out, h=hh, start_idx=0), r
        )
        idx = torch.from_numpy(
            fpsample.bucket_fps_kdline_sampling(arr, n_out, h=hh, start_idx=0).astype(np.int64)
        )
        rows.append(
            (
                f"fpsample `bucket_fps_kdline_sampling` h={hh}" + (" (used)" if hh == 6 else ""),
                med,
                best,
                fps_coverage(cloud, cloud[idx]),
            )
        )
    med, best = _time(lambda: fpsample.fps_sampling(arr, n_out, start_idx=0), 1)
    rows.append(("fpsample `fps_sampling` (vanilla exact)", med, best, exact_cov))
    if args.skip_torch_fps:
        rows.append(
            ("torch exact (skipped: --skip-torch-fps)", float("nan"), float("nan"), float("nan"))
        )
    else:
        med, best = _time(lambda: _fps_torch(cloud, n_out, 0), 1)
        idx = _fps_torch(cloud, n_out, 0)
        rows.append(("torch exact, one frame (CPU)", med, best, fps_coverage(cloud, cloud[idx])))
        frames = 4
        batch = (depth.expand(frames, h, w), k.expand(frames, 3, 3), e.expand(frames, 4, 4))
        med, best = _time(
            lambda: depth_to_point_cloud(
                *batch, num_points=n_out, workspace=WORKSPACE, fps_backend="torch"
            ),
            1,
        )
        rows.append(
            (
                f"torch exact batched, {frames} frames (CPU), per frame",
                med / frames,
                best / frames,
                float("nan"),
            )
        )
    g = torch.Generator().manual_seed(0)
    rand = torch.randperm(cloud.shape[0], generator=g)[:n_out]
    rows.append(
        ("random subset (reference)", float("nan"), float("nan"), fps_coverage(cloud, cloud[rand]))
    )
    print("| method | median ms | best ms | coverage mm | vs exact |")
    print("|---|---:|---:|---:|---:|")
    for name, med, best, cov in rows:
        ratio = cov / exact_cov if cov == cov else float("nan")
        print(f"| {name} | {med:.1f} | {best:.1f} | {cov * 1e3:.2f} | {ratio:.3f}x |")

    print("\n### Depth -> point cloud, whole pipeline, one core\n")
    print("| step | median ms | best ms |")
    print("|---|---:|---:|")
    med, best = _time(lambda: back_project(depth, k, e), r)
    print(f"| back-projection 256 x 256 | {med:.1f} | {best:.1f} |")
    g = torch.Generator().manual_seed(0)
    med, best = _time(
        lambda: depth_to_point_cloud(
            depth, k, e, num_points=n_out, workspace=WORKSPACE, generator=g
        ),
        r,
    )
    print(f"| `depth_to_point_cloud` -> 4,096 (back-project, crop, FPS) | {med:.1f} | {best:.1f} |")
    td = TensorDict({DEPTH_KEY: depth, INTRINSICS_KEY: k, EXTRINSICS_KEY: e}, [])
    t = DepthToPointCloud(n_out, workspace=WORKSPACE, seed=0)
    med, best = _time(lambda: t(td.clone(False)), r)
    print(f"| `DepthToPointCloud` transform, one env step | {med:.1f} | {best:.1f} |")
    k84, e84 = _camera(84, 84)
    d84 = _render(k84, e84, 84, 84)
    med, best = _time(
        lambda: depth_to_point_cloud(
            d84, k84.float(), e84.float(), num_points=512, workspace=WORKSPACE, generator=g
        ),
        r,
    )
    print(
        f"| `depth_to_point_cloud` 84 x 84 -> 512 (FACTS' small preset) | {med:.2f} | {best:.2f} |"
    )


# --------------------------------------------------------------------------- windows
def _build_dataset(root: Path, episodes: int, length: int) -> None:
    g = torch.Generator().manual_seed(0)
    with DemonstrationWriter(
        root, metadata={"bench": "bench_data.py"}, capacity=episodes * length
    ) as w:
        for _ in range(episodes):
            w.add_episode(
                TensorDict(
                    {
                        RGB_KEY: torch.randint(
                            0, 256, (length, 3, 96, 96), dtype=torch.uint8, generator=g
                        ),
                        POINT_CLOUD_KEY: torch.randn(length, 1024, 3, generator=g),
                        PROPRIO_KEY: torch.randn(length, 9, generator=g),
                        ACTION_KEY: torch.randn(length, 9, generator=g),
                    },
                    [length],
                )
            )


def bench_windows(args) -> float:
    torch.set_num_threads(args.threads)
    episodes, length = (20, 200) if args.quick else (100, 200)
    root = Path(args.data_dir) if args.data_dir else Path(tempfile.mkdtemp(prefix="bench_data_"))
    t = time.perf_counter()
    if not (root / "metadata.json").exists():
        _build_dataset(root, episodes, length)
    build = time.perf_counter() - t
    warm = load_demonstrations(root, horizon=2)
    for key in (RGB_KEY, POINT_CLOUD_KEY):  # page cache warm: figures are for a cached dataset
        float(warm.storage._storage.get(key)[: len(warm)].float().sum())
    del warm
    print(
        f"\n### Window sampling, batch 128, {episodes} episodes x {length} steps "
        f"(3 x 96 x 96 uint8 + 1,024 x 3 points + proprio 9 + action 9), {args.threads} thread(s)\n"
    )
    print(
        f"Dataset written in {build:.1f} s ({episodes * length / max(build, 1e-9):,.0f} steps/s, "
        "episode by episode with atomic commits).\n"
    )
    print("| windows | prefetch | ms / batch | windows / s |")
    print("|---|---:|---:|---:|")
    best_rate = 0.0
    n_batches = 10 if args.quick else 40
    for to, horizon in ((2, 16), (3, 8)):
        for prefetch in (None, 4):
            rb = load_demonstrations(
                root, horizon=horizon, n_obs_steps=to, batch_size=128, prefetch=prefetch, seed=0
            )
            for _ in range(5):
                rb.sample()  # warm the page cache and the prefetch queue
            t = time.perf_counter()
            for _ in range(n_batches):
                rb.sample()
            dt = (time.perf_counter() - t) / n_batches
            rate = 128 / dt
            best_rate = max(best_rate, rate)
            print(f"| To={to}, T={horizon} | {prefetch or '-'} | {dt * 1e3:.1f} | {rate:,.0f} |")
            del rb
    if not args.data_dir:
        shutil.rmtree(root, ignore_errors=True)
    return best_rate


def bench_train_step(args) -> None:
    """A training step of the lead's policy on one sample batch, for scale."""
    try:
        from dipole_trl import DiffusionLoss, make_policy
    except ImportError as err:
        print(f"\n(training-step reference skipped: {err})")
        return
    torch.set_num_threads(args.threads)
    policy = make_policy(
        "dipole",
        action_dim=9,
        proprio_dim=9,
        image_size=96,
        num_points=1024,
        n_obs_steps=2,
        horizon=16,
        n_action_steps=8,
        down_dims=(64, 128, 256),
    )
    loss = DiffusionLoss(policy)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    g = torch.Generator().manual_seed(0)
    batch = TensorDict(
        {
            RGB_KEY: torch.randint(0, 256, (128, 2, 3, 96, 96), dtype=torch.uint8, generator=g),
            POINT_CLOUD_KEY: torch.randn(128, 2, 1024, 3, generator=g),
            PROPRIO_KEY: torch.randn(128, 2, 9, generator=g),
            ACTION_KEY: torch.rand(128, 16, 9, generator=g) * 2 - 1,
            "action_is_pad": torch.zeros(128, 16, dtype=torch.bool),
        },
        [128],
    )

    def step():
        opt.zero_grad()
        loss(batch)["loss_diffusion"].backward()
        opt.step()

    med, best = _time(step, 2)
    print(
        f"\nTraining step of `make_policy('dipole', image_size=96, num_points=1024, "
        f"down_dims=(64, 128, 256))`, batch 128 x To 2, T 16, {args.threads} thread(s): "
        f"median {med / 1e3:.2f} s (best {best / 1e3:.2f} s)."
    )


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--quick", action="store_true", help="fewer repeats and a smaller dataset")
    p.add_argument("--repeats", type=int, default=None, help="timing repeats (default 30, quick 3)")
    p.add_argument(
        "--threads", type=int, default=2, help="torch threads for window sampling and training"
    )
    p.add_argument("--data-dir", default=None, help="reuse / keep the sampling dataset here")
    p.add_argument("--skip-fps", action="store_true")
    p.add_argument("--skip-torch-fps", action="store_true", help="skip the slow torch FPS on CPU")
    p.add_argument("--skip-windows", action="store_true")
    p.add_argument("--skip-train", action="store_true")
    args = p.parse_args()
    args.repeats = args.repeats or (3 if args.quick else 30)
    print(
        f"bench_data.py on {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads available, fpsample {getattr(fpsample, '__version__', '?')}"
    )
    if not args.skip_fps:
        bench_fps(args)
    if not args.skip_windows:
        bench_windows(args)
    if not args.skip_train:
        bench_train_step(args)


if __name__ == "__main__":
    main()
