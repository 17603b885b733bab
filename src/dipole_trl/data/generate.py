"""Demonstration generation: the scripted expert through a TorchRL collector into a dataset.

Usage::

    python -m dipole_trl.data.generate --task close_box --level L0 --episodes 100 \\
        --out data/close_box_L0 [--split iid] [--workers 2] [--image-size 256] [--num-points 4096] \\
        [--dart-noise 0.005 [--dart-steps 16]]

The expert's action is an observation of the env (``make_env(..., expert=True)`` adds
``"expert_action"``), so the policy of the collector only copies it to ``"action"``
and works the same in worker processes (``--workers K`` runs a ``MultiSyncCollector``).
Episode ``a`` (the *attempt* index) of the seeded stream has a layout fixed by
``(--seed, a)``; worker ``w`` plays attempts ``start + w, start + w + K, ...``. Finished
attempts are written in attempt order, successful ones only, through
:class:`~dipole_trl.data.DemonstrationWriter`; each stored episode records its attempt.
After an interruption the same command resumes after the last stored attempt: nothing
is written twice and the dataset equals an uninterrupted run's. The last line printed is
one JSON object: ``{"task", "level", "split", "episodes", "attempts", "successes", ...}``
(``episodes`` in the dataset, ``attempts`` / ``successes`` of this run).

``--dart-noise SIGMA`` (metres) perturbs the expert's execution and stores its corrective
labels (DART, :mod:`dipole_trl.data.dart`); ``--dart-steps K`` perturbs only the first
``K`` steps of each episode. The metadata records ``dart_noise`` and ``dart_steps``, and a
dataset is never resumed with other values.

It runs on any task of :func:`dipole_trl.envs.make_env`, MetaWorld's included
(``--task metaworld/box-close``).
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import sys
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import StepCounter
from torchrl.weight_update import SharedMemWeightSyncScheme
from tqdm import tqdm

from dipole_trl.configs.scene import Scene
from dipole_trl.data import DemonstrationWriter
from dipole_trl.data.dart import DartExpertPolicy
from dipole_trl.envs.core import episode_seed_of
from dipole_trl.envs.make import TASKS, benchmark_version_of, make_env, task_class
from dipole_trl.envs.observation import EPISODE_KEY, EXPERT_ACTION_KEY
from dipole_trl.envs.randomization import LEVELS, SPLITS
from dipole_trl.keys import (
    ACTION_KEY,
    DEPTH_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)

__all__ = ["generate", "main", "STORED_KEYS"]

logger = logging.getLogger(__name__)
STORED_KEYS = (
    RGB_KEY,
    DEPTH_KEY,
    INTRINSICS_KEY,
    EXTRINSICS_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
    PROPRIO_KEY,
    ACTION_KEY,
)
"""What a stored step holds (benchmark version 2 added ``POINT_COLOR_KEY``); its
``ACTION_KEY`` is the expert's action at that step (the label, also under DART noise)."""


def expert_policy(dart_noise: float = 0.0, seed: int = 0, dart_steps: int = 0) -> TensorDictModule:
    """The collector's policy: the env's ``"expert_action"`` becomes ``"action"``, with
    DART noise on the executed position (of the first ``dart_steps`` steps) when
    ``dart_noise > 0``."""
    if dart_noise > 0.0:
        return DartExpertPolicy(dart_noise, seed, dart_steps)
    return TensorDictModule(torch.nn.Identity(), in_keys=[EXPERT_ACTION_KEY], out_keys=[ACTION_KEY])


def _worker_env(threads: int | None, dart: bool, scene: Scene, **kwargs):
    """``make_env(scene)`` (with a ``StepCounter`` for the DART noise) in a collector
    worker, with that process's torch threads set first; ``dart``: the expert follows the
    execution."""
    if threads is not None:
        torch.set_num_threads(threads)
    env = make_env(scene, **kwargs)
    sim = env.base_env.sim
    if hasattr(sim, "EXPERT_FOLLOWS_EXECUTION"):
        sim.EXPERT_FOLLOWS_EXECUTION = dart
    env.append_transform(StepCounter())
    return env


def _stored(episode: TensorDict) -> TensorDict:
    """The stored keys of a finished episode, the expert's action as its ``"action"``."""
    stored = episode.select(*STORED_KEYS)
    return stored.set(ACTION_KEY, episode.get(EXPERT_ACTION_KEY))


def _next_attempt(writer: DemonstrationWriter) -> int:
    episodes = writer.metadata.get("episodes", [])
    if not episodes:
        return 0
    return int(episodes[-1].get("info", {}).get("attempt", len(episodes) - 1)) + 1


def generate(
    task: str | Scene,
    level: str | None = None,
    episodes: int | None = None,
    out: str | None = None,
    *,
    split: str | None = None,
    workers: int = 1,
    seed: int | None = None,
    image_size: int | None = None,
    num_points: int | None = None,
    variant: str | None = None,
    max_attempts: int | None = None,
    threads: int | None = 1,
    progress: bool = True,
    dart_noise: float = 0.0,
    dart_steps: int = 0,
) -> dict:
    """Fills ``out`` with ``episodes`` successful expert episodes; returns the summary dict.

    The cell is a :class:`~dipole_trl.configs.scene.Scene` (``generate(scene,
    episodes=N, out=DIR)``: its task, level, split, variant, sizes, seed and suite
    options), or the loose ``task, level`` with ``split="iid"``, ``seed=0``,
    ``image_size=256``, ``num_points=4096``, ``variant=None`` by default. The metadata
    records the scene's fields (and its suite options, when it has any).

    ``dart_noise`` (metres, >= 0) is the standard deviation of the Gaussian noise added to
    the executed position of each expert action (DART); the stored actions stay the
    expert's labels. ``dart_steps > 0`` adds it to the first ``dart_steps`` steps of each
    episode only.

    ``threads`` sets the torch threads of each worker process (``None``: leave them); the
    calling process is left alone (the command sets it with ``--threads``).

    Raises:
        ValueError: unknown task, level or split; a negative ``dart_noise``; a
            ``dart_steps`` that is negative, or set without ``dart_noise``;
            contradicting settings when resuming.
        TypeError: a scene together with one of its own fields, or no ``episodes`` / ``out``.
        RuntimeError: ``max_attempts`` (default ``4 * episodes + 20``) ran out.
    """
    loose = dict(
        split=split, seed=seed, image_size=image_size, num_points=num_points, variant=variant
    )
    if isinstance(task, Scene):
        given = sorted(k for k, v in {**loose, "level": level}.items() if v is not None)
        if given:
            raise TypeError(f"generate(scene): the scene holds {given}; use scene.replace(...)")
        scene = task
    else:
        if level not in LEVELS or (split or "iid") not in SPLITS:
            raise ValueError(
                f"level / split: got {level!r} / {split!r}, expected one of {LEVELS} / {SPLITS}"
            )
        defaults = dict(split="iid", seed=0, image_size=256, num_points=4096, variant=None)
        scene = Scene(task, level, **{k: v if v is not None else defaults[k] for k, v in loose.items()})
    if episodes is None or out is None:
        raise TypeError("generate: episodes and out are required")
    task, level, split, seed = scene.task, scene.level, scene.split, scene.seed
    cls = task_class(task)
    if not dart_noise >= 0.0:
        raise ValueError(f"dart_noise: got {dart_noise!r}, expected a standard deviation >= 0")
    if not (isinstance(dart_steps, int) and dart_steps >= 0):
        raise ValueError(f"dart_steps: got {dart_steps!r}, expected an integer >= 0")
    if dart_steps and not dart_noise > 0.0:
        raise ValueError(f"dart_steps: got {dart_steps} with dart_noise 0, expected a noise > 0")
    metadata = {
        "task": task,
        "benchmark_version": benchmark_version_of(task, level),
        "level": level,
        "split": split,
        "variant": scene.variant,
        "seed": seed,
        "image_size": scene.image_size,
        "num_points": scene.num_points,
        "control_hz": round(1.0 / cls.CONTROL_DT),
        "max_steps": cls.MAX_STEPS,
        "action": cls.ACTION_DOC,
        "proprio": cls.PROPRIO_DOC,
        "camera": cls.CAMERA_DOC,
        "workspace": [list(b) for b in cls.WORKSPACE],
        "episode_seed": "dipole_trl.envs.core.episode_seed_of(seed, attempt)",
        "dart_noise": float(dart_noise),
        "dart_steps": dart_steps,
    }
    if scene.options:  # only a suite that has options records them (older data unchanged)
        metadata["scene_options"] = dict(scene.options)
    writer = DemonstrationWriter(out, metadata=metadata)
    start_attempt = _next_attempt(writer)
    attempts = successes = 0
    max_attempts = 4 * episodes + 20 if max_attempts is None else max_attempts
    result = {
        "task": task,
        "level": level,
        "split": split,
        "out": str(out),
        "resumed_at": writer.num_episodes,
    }
    if writer.num_episodes >= episodes:
        writer.close()
        return {**result, "episodes": writer.num_episodes, "attempts": 0, "successes": 0}
    workers = max(1, int(workers))
    factories = [
        functools.partial(
            _worker_env,
            threads if workers > 1 else None,
            dart_noise > 0.0,
            scene,
            expert=True,
            episode_offset=start_attempt + w,
            episode_stride=workers,
        )
        for w in range(workers)
    ]
    frames = cls.MAX_STEPS
    kwargs = dict(
        frames_per_batch=frames * workers, total_frames=-1, auto_register_policy_transforms=False
    )
    if workers == 1:
        collector = Collector(factories[0], expert_policy(dart_noise, seed, dart_steps), **kwargs)
    else:
        # The expert policy has no weights; opting in to TorchRL 0.16's atomic default
        # only silences the FutureWarning of every multi-worker run.
        schemes = {"policy": SharedMemWeightSyncScheme(atomic=True)}
        collector = MultiSyncCollector(
            factories,
            expert_policy(dart_noise, seed, dart_steps),
            weight_sync_schemes=schemes,
            **kwargs,
        )
    bar = tqdm(
        total=episodes,
        initial=writer.num_episodes,
        desc=f"{task} {level} {split}",
        disable=not progress,
    )
    running: dict[int, list[TensorDict]] = {}
    finished: dict[int, TensorDict | None] = {}
    expected = start_attempt
    try:
        for batch in collector:
            for step in batch.reshape(-1).unbind(0):
                attempt = int(step[EPISODE_KEY].item())
                running.setdefault(attempt, []).append(step)
                if step["next", "done"].item():
                    steps = running.pop(attempt)
                    ok = bool(steps[-1]["next", "success"].item())
                    finished[attempt] = _stored(torch.stack(steps)) if ok else None
            while expected in finished and writer.num_episodes < episodes:
                episode = finished.pop(expected)
                attempts += 1
                if episode is not None:
                    successes += 1
                    info = {"attempt": expected, "episode_seed": episode_seed_of(seed, expected)}
                    writer.add_episode(episode, info=info)
                    bar.update(1)
                expected += 1
            if writer.num_episodes >= episodes:
                break
            if attempts >= max_attempts:
                raise RuntimeError(
                    f"{task} {level} {split}: {successes} successes in {attempts} attempts; "
                    f"{episodes - writer.num_episodes} episodes still missing"
                )
    finally:
        collector.shutdown()
        bar.close()
        total = writer.num_episodes
        writer.close()
    return {**result, "episodes": total, "attempts": attempts, "successes": successes}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description="Scripted-expert demonstrations into a dataset directory."
    )
    parser.add_argument("--task", required=True, help=f"one of {sorted(TASKS)} or metaworld/<name>")
    parser.add_argument("--level", default="L0", help=f"one of {list(LEVELS)}")
    parser.add_argument(
        "--split", default="iid", help=f"one of {list(SPLITS)} (demonstrations: iid)"
    )
    parser.add_argument(
        "--episodes", type=int, required=True, help="successful episodes wanted in total"
    )
    parser.add_argument("--out", required=True, help="dataset directory (created or resumed)")
    parser.add_argument("--workers", type=int, default=1, help="collector worker processes")
    parser.add_argument("--seed", type=int, default=0, help="seeds the stream of episode layouts")
    parser.add_argument("--image-size", type=int, default=256)
    parser.add_argument("--num-points", type=int, default=4096)
    parser.add_argument("--variant", default=None, help="zero-shot variant (default: none)")
    parser.add_argument(
        "--dart-noise",
        type=float,
        default=0.0,
        help="metres: Gaussian noise on the executed position of each expert action, the "
        "expert's corrections stored as labels (DART; default 0: clean execution)",
    )
    parser.add_argument(
        "--dart-steps",
        type=int,
        default=0,
        help="with --dart-noise: perturb only the first K steps of each episode (the pick "
        "tasks' approach; default 0: every step)",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads of this process (1: the env's small tensor ops are 10-25x slower "
        "with 2 threads on a busy 2-core machine)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    logging.basicConfig(level=logging.WARNING)
    os.environ.setdefault("MUJOCO_GL", "egl")
    start = time.time()
    try:
        scene = Scene(  # the command line's scene, passed whole
            args.task,
            args.level,
            args.split,
            args.variant,
            image_size=args.image_size,
            num_points=args.num_points,
            seed=args.seed,
        )
        summary = generate(
            scene,
            episodes=args.episodes,
            out=args.out,
            workers=args.workers,
            threads=max(1, args.threads),
            dart_noise=args.dart_noise,
            dart_steps=args.dart_steps,
        )
    except ValueError as err:
        parser.error(str(err))
    summary["seconds"] = round(time.time() - start, 1)
    sys.stdout.write(json.dumps(summary) + "\n")


if __name__ == "__main__":
    main()
