"""The GPU figures of the project in one run: training step, chunks, point sampler, CPU / GPU.

Usage::

    bash bench/gpu.sh OUT_DIR                    # on a GPU machine (fits 10 min on an H100)
    python bench/bench_gpu.py --out OUT_DIR      # the same, without the wrapper
    python bench/bench_gpu.py --cpu-reduced --out /tmp/gpu_bench   # tiny sizes, ~1 min on CPU

Records, into ``OUT_DIR/gpu_bench.md`` (a markdown table, written after every section so
that a run cut short keeps what it measured) and ``OUT_DIR/gpu_bench.json``, in the order
of what a user asks before renting GPUs:

* the paper preset's training step at batch 128 (forward + backward + AdamW on random
  inputs at 256 px, 4,096 points, To 3): samples/s and peak GPU memory, bf16 and fp32
  (TF32, as the preset runs), each in both image layouts (NCHW, channels-last);
* the data path at paper size: batches of 128 windows read from a demonstration buffer
  on disk (256 px, 4,096 points, To 3, horizon 16), prefetched, pinned and copied to the
  GPU as the training job does: samples/s, to set against the step's;
* one chunk (encode + sample) of the paper policy with DDPM-100 and DDIM-10, at batch 1
  and at the evaluation batch (``--eval-batch``, the recipe's 10 envs), eager;
* point sampling: farthest-point sampling of a cropped cloud of 26,000 points to 4,096,
  and ``depth_to_point_cloud`` from a 256 x 256 depth map (back-projection + FPS);
* the chunks again with :meth:`~dipole_trl.policy.DiffusionPolicy.compile_sampler`
  (``default`` mode, then ``reduce-overhead``: CUDA graphs), the first call
  (compilation) timed apart;
* 200 training steps of the quick preset (64 px, 256 points, To 1, U-Net (64, 128, 256),
  batch 32, bf16 where the device has it) on the GPU and on the CPU: their ratio.

Each section runs only if ``--budget`` seconds leave room for it (a skipped row says so).
It imports torch, tensordict, torchrl and the package's pure-torch modules only (no
MuJoCo, gymnasium or tyro: ``bash bench/gpu.sh`` ships the wheels a bare GPU machine
lacks). Without CUDA, or with ``--cpu-reduced``, every section runs at tiny sizes on the
CPU (compiled with the ``eager`` backend: dynamo only), so that the script and its rows
are tested here (``tests/test_bench_gpu.py``, from a venv without those packages).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import torch
from tensordict import TensorDict

from dipole_trl import DiffusionLoss, keys, make_optimizer, make_policy
from dipole_trl.data import DemonstrationBuffer, DemonstrationWriter
from dipole_trl.configs.run import preset_policy_fields
from dipole_trl.runtime import MEMORY_FORMATS, resolve_memory_format, set_memory_format
from dipole_trl.optim import autocast_dtype
from dipole_trl.transforms.fps import farthest_point_sampling
from dipole_trl.transforms.point_cloud import depth_to_point_cloud

#: Row labels every run writes (a measured value or the reason it was skipped).
REQUIRED_ROWS = (
    "paper training step, batch 128",
    "chunk DDPM-100, batch 1",
    "chunk DDPM-100, evaluation batch",
    "chunk DDIM-10, batch 1",
    "chunk DDIM-10, evaluation batch",
    "point sampling, 4,096 points",
    "quick preset, 200 training steps",
    "paper data path, batch 128",
)
PAPER = dict()  # PolicyConfig's defaults are the paper's Table S1
QUICK = preset_policy_fields("quick")  # the training job's own preset
TINY = dict(image_size=32, num_points=64, down_dims=(16, 32, 64))


class Report:
    """Rows ``(measurement, setting, value)``, rewritten to disk after every section."""

    def __init__(self, out: Path, header: list[str]) -> None:
        self.out, self.header, self.rows = out, header, []
        out.mkdir(parents=True, exist_ok=True)

    def add(self, measurement: str, setting: str, value: str, **raw) -> None:
        self.rows.append(dict(measurement=measurement, setting=setting, value=value, **raw))
        print(f"| {measurement} | {setting} | {value} |", flush=True)

    def write(self) -> None:
        lines = ["# GPU benchmark", "", *self.header, ""]
        lines += ["| measurement | setting | value |", "|---|---|---|"]
        lines += [f"| {r['measurement']} | {r['setting']} | {r['value']} |" for r in self.rows]
        (self.out / "gpu_bench.md").write_text("\n".join(lines) + "\n")
        (self.out / "gpu_bench.json").write_text(
            json.dumps(
                {"header": self.header, "required": list(REQUIRED_ROWS), "rows": self.rows},
                indent=1,
            )
        )


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn: Callable[[], object], device: torch.device, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - start)
    return times


def _peak_gib(device: torch.device) -> str:
    if device.type != "cuda":
        return "peak memory: - (CPU)"
    return f"peak {torch.cuda.max_memory_allocated(device) / 2**30:.1f} GiB"


def _observations(policy, batch: int, device: torch.device, *, actions: bool) -> TensorDict:
    c = policy.config
    b, to, s, n = batch, c.n_obs_steps, c.image_size, c.num_points
    data = {
        keys.RGB_KEY: torch.randint(0, 256, (b, to, 3, s, s), dtype=torch.uint8, device=device),
        keys.POINT_CLOUD_KEY: torch.randn(b, to, n, 3, device=device),
        keys.PROPRIO_KEY: torch.randn(b, to, c.proprio_dim, device=device),
    }
    if actions:
        data[keys.ACTION_KEY] = torch.rand(b, c.horizon, c.action_dim, device=device) * 2 - 1
        data[keys.ACTION_PAD_KEY] = torch.zeros(b, c.horizon, dtype=torch.bool, device=device)
    return TensorDict(data, batch_size=[b], device=device)


def _train_step(policy, amp_dtype, next_batch: Callable[[], TensorDict]):
    loss_module, optimizer = DiffusionLoss(policy), make_optimizer(policy)
    device_type = next(policy.parameters()).device.type

    def step() -> None:
        batch = next_batch()
        with torch.autocast(device_type, dtype=amp_dtype or torch.float32, enabled=bool(amp_dtype)):
            loss = loss_module(batch)["loss_diffusion"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return step


# ---------------------------------------------------------------------------- sections
def paper_training_step(report: Report, device: torch.device, reduced: bool) -> None:
    batch, repeats = (4, 2) if reduced else (128, 5)
    precisions = ("fp32",) if reduced else ("bf16", "fp32")  # bf16: the preset's on CUDA
    for precision in precisions:
        for layout in ("contiguous", "channels_last"):  # contiguous: the preset's on CUDA
            torch.manual_seed(0)
            policy = make_policy(
                "dipole", action_dim=9, proprio_dim=9, **(TINY if reduced else PAPER)
            )
            set_memory_format(policy.to(device).train(), MEMORY_FORMATS[layout])
            data = _observations(policy, batch, device, actions=True)
            step = _train_step(policy, autocast_dtype(precision, device), lambda data=data: data)
            step()  # warm-up (cuDNN autotuning, allocator)
            if device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(device)
            seconds = statistics.median(_timed(step, device, repeats))
            report.add(
                REQUIRED_ROWS[0],
                f"{precision}, {layout}, batch {batch}"
                + (" (reduced: tiny model)" if reduced else ""),
                f"{batch / seconds:,.1f} samples/s ({seconds * 1e3:,.0f} ms a step), "
                f"{_peak_gib(device)}",
                samples_per_s=batch / seconds,
                precision=precision,
                memory_format=layout,
                peak_bytes=torch.cuda.max_memory_allocated(device)
                if device.type == "cuda"
                else None,
            )
            del data, step, policy
            if device.type == "cuda":
                torch.cuda.empty_cache()


def data_path(report: Report, device: torch.device, reduced: bool) -> None:
    """Batches of the paper's windows from a buffer on disk, to the device, as training reads them."""
    batch, batches = (4, 3) if reduced else (128, 20)
    fields = {**TINY, "n_obs_steps": 3} if reduced else PAPER
    config = make_policy("dipole", action_dim=9, proprio_dim=9, **fields).config
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "demos"
        start = time.perf_counter()
        episodes, length = (3, 24) if reduced else (12, 60)
        _write_dataset(root, config, episodes=episodes, length=length)
        written = time.perf_counter() - start
        buffer = DemonstrationBuffer.for_policy(
            root,
            config,
            batch_size=batch,
            prefetch=1 if device.type == "cuda" else None,  # the training job's default
            device=device,
            seed=0,
        )
        buffer.sample()  # warm-up: the prefetch thread, pinned buffers
        seconds = sum(_timed(buffer.sample, device, batches)) / batches
        buffer.shutdown()
    s, n = config.image_size, config.num_points
    report.add(
        REQUIRED_ROWS[7],
        f"{s} px, {n:,} points, To {config.n_obs_steps}, horizon {config.horizon}; "
        f"{episodes} x {length} steps on disk (written in {written:.0f} s), "
        + ("prefetched, pinned" if device.type == "cuda" else "CPU, no prefetch")
        + (" (reduced)" if reduced else ""),
        f"{batch / seconds:,.0f} samples/s ({seconds * 1e3:,.1f} ms a batch)",
        samples_per_s=batch / seconds,
    )


def _chunk_policy(device: torch.device, reduced: bool):
    torch.manual_seed(0)
    policy = make_policy("dipole", action_dim=9, proprio_dim=9, **(TINY if reduced else PAPER))
    # the layout the training job picks for the device ("auto")
    return set_memory_format(policy.to(device).eval(), resolve_memory_format("auto", device))


def chunks(
    report: Report,
    device: torch.device,
    reduced: bool,
    eval_batch: int,
    *,
    compiled: str | None,
    budget: Callable[[], float],
) -> None:
    """One chunk (encode + sample) per sampler and batch, eager or compiled in ``compiled`` mode."""
    policy = _chunk_policy(device, reduced)
    label = "eager"
    if compiled is not None:  # the reduced run traces with dynamo only: no C++ compile
        label = "compiled (dynamo, eager backend)" if reduced else f"compiled ({compiled})"
        policy.compile_sampler(**(dict(backend="eager") if reduced else dict(mode=compiled)))
    repeats = 2 if reduced else 3
    # a new batch size compiles the step again: ~1-2 min for the paper U-Net
    need = 5 if reduced else (30 if compiled is None else 150)
    for batch, name in ((1, "batch 1"), (eval_batch, "evaluation batch")):
        obs = _observations(policy, batch, device, actions=False)
        skip = budget() < need
        first = None
        for sampler, steps, row in (("ddpm", 100, 1), ("ddim", 10, 3)):
            measurement = REQUIRED_ROWS[row + (name != "batch 1")]
            if skip:
                report.add(measurement, f"{label}, batch {batch}", "skipped: out of --budget")
                continue
            policy.set_sampler(sampler, steps)
            if first is None:  # the first call compiles (or warms up) the step at this batch
                first = _timed(lambda o=obs: policy(o.clone()), device, 1)[0]
            seconds = statistics.median(_timed(lambda o=obs: policy(o.clone()), device, repeats))
            note = f"; first call {first:.1f} s" if compiled is not None else ""
            report.add(
                measurement,
                f"{label}, batch {batch}",
                f"{seconds * 1e3:,.1f} ms a chunk (encode + {steps} steps){note}",
                seconds=seconds,
                batch=batch,
                compiled=compiled,
            )
    if device.type == "cuda":
        torch.cuda.empty_cache()


def point_sampler(report: Report, device: torch.device, reduced: bool) -> None:
    cloud, points = (2_000, 512) if reduced else (26_000, 4096)
    gen = torch.Generator(device=device).manual_seed(0)
    # a cropped tabletop cloud: a table plane and a box on it, as the workspace crop leaves
    table = torch.rand(cloud * 3 // 4, 3, generator=gen, device=device) * torch.tensor(
        [0.6, 0.5, 0.002], device=device
    )
    box = torch.rand(cloud - table.shape[0], 3, generator=gen, device=device) * 0.08
    xyz = torch.cat([table, box + torch.tensor([0.3, 0.2, 0.0], device=device)])

    def row(call, setting: str, frames: int, value) -> None:
        """Times ``call`` (warmed up once) and adds its row; ``value(seconds)`` says it."""
        call()
        seconds = statistics.median(_timed(call, device, 2 if reduced else 5))
        report.add(
            REQUIRED_ROWS[5],
            setting + (" (reduced, CPU)" if reduced else ""),
            value(seconds),
            ms_per_frame=seconds * 1e3 / frames,
            frames=frames,
        )

    def fps(xyz=xyz):
        return farthest_point_sampling(xyz, points, backend="torch", start_index=0)

    row(
        fps,
        f"FPS of a cropped cloud, {cloud:,} -> {points:,} points",
        1,
        lambda seconds: f"{seconds * 1e3:,.1f} ms a cloud ({1 / seconds:,.0f} clouds/s)",
    )
    side = 64 if reduced else 256
    f = (side / 2) / torch.tan(torch.deg2rad(torch.tensor(55.0 / 2)))
    k = torch.tensor([[f, 0, (side - 1) / 2], [0, f, (side - 1) / 2], [0, 0, 1]], device=device)
    for frames in (1, 8):
        gen = torch.Generator(device=device).manual_seed(0)
        # a table 1 m below the camera with a raised box: every pixel valid
        depth = torch.ones(frames, side, side, device=device)
        depth[:, side // 3 : side // 2, side // 3 : side // 2] = 0.8
        depth = depth + 0.002 * torch.randn(depth.shape, generator=gen, device=device)

        def sample(depth=depth, frames=frames):
            return depth_to_point_cloud(
                depth,
                k.expand(frames, 3, 3),
                torch.eye(4, device=device).expand(frames, 4, 4),
                num_points=points,
                fps_backend="torch",
            )

        row(
            sample,
            f"{side} x {side} depth -> {points:,} points, {frames} frame(s)",
            frames,
            lambda seconds, frames=frames: (
                f"{seconds * 1e3 / frames:,.1f} ms a frame ({seconds * 1e3:,.1f} ms the call)"
            ),
        )


def _write_dataset(root: Path, config, episodes: int, length: int) -> None:
    g = torch.Generator().manual_seed(0)
    s, n = config.image_size, config.num_points
    with DemonstrationWriter(root) as writer:
        for _ in range(episodes):
            writer.add_episode(
                TensorDict(
                    {
                        keys.RGB_KEY: torch.randint(
                            0, 256, (length, 3, s, s), dtype=torch.uint8, generator=g
                        ),
                        keys.POINT_CLOUD_KEY: torch.randn(length, n, 3, generator=g),
                        keys.PROPRIO_KEY: torch.randn(length, 9, generator=g),
                        keys.ACTION_KEY: torch.rand(length, 9, generator=g) * 2 - 1,
                    },
                    [length],
                )
            )


def quick_steps(
    report: Report, device: torch.device, reduced: bool, budget: Callable[[], float]
) -> None:
    steps, batch = (5, 4) if reduced else (200, 32)
    fields = {**QUICK, **TINY, "n_obs_steps": 1} if reduced else QUICK
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "demos"
        config = make_policy("dipole", action_dim=9, proprio_dim=9, **fields).config
        _write_dataset(root, config, episodes=4 if reduced else 20, length=24 if reduced else 100)
        seconds = {}
        for where in dict.fromkeys([device, torch.device("cpu")]):
            if where.type == "cpu" and device.type == "cuda" and budget() < 150:
                seconds[where.type] = None
                continue
            torch.manual_seed(0)
            policy = make_policy("dipole", action_dim=9, proprio_dim=9, **fields).to(where).train()
            set_memory_format(policy, resolve_memory_format("auto", where))
            buffer = DemonstrationBuffer.for_policy(
                root,
                policy.config,
                batch_size=batch,
                prefetch=1 if where.type == "cuda" else None,  # the recipe's default
                device=where,
                seed=0,
            )
            step = _train_step(policy, autocast_dtype("auto", where), buffer.sample)
            step()  # warm-up
            seconds[where.type] = sum(_timed(step, where, steps))
            buffer.shutdown()
            precision = "bf16" if autocast_dtype("auto", where) else "fp32"
            report.add(
                REQUIRED_ROWS[6],
                f"{where.type}, batch {batch}, {steps} steps, {precision}"
                + (" (reduced: tiny model)" if reduced else ""),
                f"{seconds[where.type]:.1f} s ({steps * batch / seconds[where.type]:,.0f} samples/s)",
                seconds=seconds[where.type],
                device=where.type,
            )
        if device.type == "cuda":
            ratio = "skipped: out of --budget"
            if seconds.get("cpu"):
                ratio = f"{seconds['cpu'] / seconds['cuda']:.1f}x (CPU time / GPU time)"
            report.add(REQUIRED_ROWS[6], "CPU / GPU", ratio)
        else:
            report.add(REQUIRED_ROWS[6], "CPU / GPU", "- (no GPU: the reduced run)")


# ---------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="directory for gpu_bench.md / .json")
    parser.add_argument("--cpu-reduced", action="store_true", help="tiny sizes on the CPU")
    parser.add_argument("--eval-batch", type=int, default=None, help="default 10 (reduced: 2)")
    parser.add_argument(
        "--budget",
        type=float,
        default=480.0,
        help="seconds for the run; a section that would not fit is skipped (a compile in "
        "flight may overrun it by a minute or two)",
    )
    args = parser.parse_args(argv)
    start = time.perf_counter()
    reduced = args.cpu_reduced or not torch.cuda.is_available()
    device = torch.device("cpu" if reduced else "cuda")
    eval_batch = args.eval_batch or (2 if reduced else 10)
    if reduced:
        torch.set_num_threads(1)

    def budget() -> float:
        return args.budget - (time.perf_counter() - start)

    card = torch.cuda.get_device_name(device) if device.type == "cuda" else "none (CPU)"
    cuda = f", CUDA {torch.version.cuda}" if device.type == "cuda" else ""
    header = [
        f"- device: {card}; torch {torch.__version__}{cuda}; "
        f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} CPU threads",
        f"- run: {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
        + ("REDUCED (tiny sizes, CPU: checks the script, measures nothing)" if reduced else "full"),
    ]
    report = Report(Path(args.out), header)
    if device.type == "cuda":  # as the paper preset runs: cuDNN autotuning, TF32 matmuls
        torch.backends.cudnn.benchmark = True
        torch.set_float32_matmul_precision("high")
        torch.backends.cudnn.allow_tf32 = True

    def chunk_section(mode):
        return lambda: chunks(report, device, reduced, eval_batch, compiled=mode, budget=budget)

    compiled = ["default"] + ([] if reduced else ["reduce-overhead"])
    # the most asked-for figures first: a run cut short keeps them
    sections = [
        ("training step", lambda: paper_training_step(report, device, reduced)),
        ("data path", lambda: data_path(report, device, reduced)),
        ("chunks eager", chunk_section(None)),
        ("point sampling", lambda: point_sampler(report, device, reduced)),
        *[(f"chunks {mode}", chunk_section(mode)) for mode in compiled],
        ("quick steps", lambda: quick_steps(report, device, reduced, budget)),
    ]
    for name, section in sections:
        try:
            section()
        except Exception as err:  # keep the rows measured so far and say what broke
            report.add("error", name, f"{type(err).__name__}: {err}"[:300].replace("|", "/"))
        report.write()
    report.header.append(f"- wall time: {time.perf_counter() - start:.0f} s")
    report.write()
    return report.out / "gpu_bench.md"


if __name__ == "__main__":
    main()
