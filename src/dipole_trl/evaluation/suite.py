"""The evaluation suite: a list of cells -> result rows, for a policy and its baselines.

Both recipes, the benchmark's expert / blind table and the experiment grid call
:func:`run_suite`, so the same cell and seed give the same row wherever it is run.

A **cell** is ``(task, level, split, variant, masked, trials)``. For every cell the
policy is evaluated (with that modality masked, through :meth:`DiffusionPolicy.masked`);
for every distinct ``(task, level, split, variant)`` the baselines asked for are
evaluated once on the same episodes:

* ``"untrained"``: the same network with its initial weights (a task it solves measures
  nothing),
* ``"blind"``: the mean demonstration replayed open loop (:func:`blind_replay`),
* ``"expert"``: the privileged scripted expert (the benchmark's ceiling).

**The seed rule** (one rule, used everywhere). An episode is named by ``(stream,
index)``; its layout is drawn from ``SeedSequence([stream, index])``
(:func:`dipole_trl.envs.core.episode_seed_of`). Demonstrations of a run with seed ``s``
are episodes ``0 .. N - 1`` of stream ``s``; evaluation episodes are ``0 .. M - 1`` of
stream :func:`eval_stream` ``(s) = 2**31 + s``. Seeds are below ``2**31``, so no
evaluation episode is ever named like a demonstration episode, and both splits and every
masking of a run play the same evaluation episodes.

Row (JSON-safe dict)::

    task, level, split, variant     the cell (variant None: the standard scenes)
    masked                          None, "rgb", "point_cloud" or "both"
    policy                          "trained", "untrained", "blind" or "expert"
    model                           the policy's model name (None for blind / expert)
    trials, successes, success_rate, mean_episode_length, seconds, stream

:func:`write_results` stores rows with the run's description as ``results.json``
(``{"format": "dipole_trl.results", "version": 1, ..., "rows": [...]}``), atomically.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from dipole_trl.atomic import write_json_atomic
from dipole_trl.envs.make import benchmark_version_of
from dipole_trl.envs.observation import EXPERT_ACTION_KEY
from dipole_trl.envs.tabletop import BENCHMARK_VERSION
from dipole_trl.evaluation.blind import blind_replay
from dipole_trl.evaluation.env import EVAL_STREAM_OFFSET
from dipole_trl.evaluation.rollout import evaluate
from dipole_trl.experiments.results import RESULTS_FORMAT, RESULTS_VERSION
from dipole_trl.keys import ACTION_CHUNK_KEY

__all__ = [
    "BASELINES",
    "read_results",
    "Cell",
    "EVAL_STREAM_OFFSET",
    "ExpertActor",
    "RESULTS_FORMAT",
    "RESULTS_VERSION",
    "eval_stream",
    "make_cells",
    "run_suite",
    "write_results",
]

Baseline = Literal["untrained", "blind", "expert"]
BASELINES: tuple[str, ...] = ("untrained", "blind", "expert")
Masked = Literal["none", "rgb", "point_cloud", "both"]


def eval_stream(seed: int) -> int:
    """The evaluation episode stream of a run seeded with ``seed`` (module docstring).

    Examples:
        >>> eval_stream(42)
        2147483690
    """
    if not 0 <= int(seed) < EVAL_STREAM_OFFSET:
        raise ValueError(f"seed: got {seed}, expected 0 <= seed < 2**31 (see the seed rule)")
    return EVAL_STREAM_OFFSET + int(seed)


@dataclass(frozen=True)
class Cell:
    """One evaluation setting: ``trials`` episodes of a task, level, split (and variant)."""

    task: str
    level: str = "L0"
    split: Literal["iid", "ood"] = "iid"
    variant: str | None = None
    masked: Masked = "none"
    trials: int = 100

    @property
    def scene(self) -> tuple[str, str, str, str | None]:
        """The episodes this cell plays: ``(task, level, split, variant)``."""
        return self.task, self.level, self.split, self.variant


def make_cells(
    tasks: str | Sequence[str],
    levels: str | Sequence[str] = "L0",
    *,
    splits: Sequence[str] = ("iid", "ood"),
    masked: Sequence[str] = ("none",),
    variants: Sequence[str | None] = (None,),
    trials: int = 100,
) -> list[Cell]:
    """The product of tasks x levels x variants x splits x maskings, in that order."""
    tasks = [tasks] if isinstance(tasks, str) else list(tasks)
    levels = [levels] if isinstance(levels, str) else list(levels)
    return [
        Cell(t, lv, s, v, m, trials)
        for t in tasks
        for lv in levels
        for v in variants
        for s in splits
        for m in masked
    ]


class ExpertActor(TensorDictModuleBase):
    """The privileged scripted expert as a one-step policy: ``"expert_action"`` -> chunk ``[*B, 1, Da]``."""

    def __init__(self) -> None:
        super().__init__()
        self.in_keys = [EXPERT_ACTION_KEY]
        self.out_keys = [ACTION_CHUNK_KEY]
        self.n_obs_steps = self.n_action_steps = 1

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.set(ACTION_CHUNK_KEY, tensordict.get(EXPERT_ACTION_KEY).unsqueeze(-2))


def _row(result: Mapping[str, Any], *, policy: str, model: str | None, stream: int) -> dict:
    keep = (
        "task",
        "level",
        "split",
        "variant",
        "masked",
        "trials",
        "successes",
        "success_rate",
        "mean_episode_length",
        "diverged",
        "seconds",
        "videos",
    )
    row = {k: result[k] for k in keep if k in result}
    row.update(policy=policy, model=model, stream=stream)
    return row


def run_suite(
    policy: TensorDictModuleBase | None,
    cells: Sequence[Cell],
    *,
    seed: int = 42,
    baselines: Sequence[Baseline] = (),
    untrained: TensorDictModuleBase | None = None,
    demonstrations: Any = None,
    num_envs: int = 10,
    parallel: bool = False,
    video_dir: str | os.PathLike | None = None,
    num_videos: int = 0,
    progress: bool = True,
    max_steps: int | None = None,
    baseline_trials: int | None = None,
) -> list[dict[str, Any]]:
    """Evaluates ``policy`` on every cell and the baselines once per scene; returns the rows.

    Args:
        policy: a :class:`~dipole_trl.policy.DiffusionPolicy` (evaluated on the device it
            is on), or ``None`` to run baselines only (the benchmark table).
        cells: what to evaluate (:func:`make_cells`).

    Keyword Args:
        seed: the run's seed; episodes come from :func:`eval_stream` ``(seed)``.
        baselines: any of ``"untrained"`` (needs ``untrained``, the network with its
            initial weights and the trained one's normalization), ``"blind"`` (needs
            ``demonstrations``: a :class:`~dipole_trl.data.DemonstrationBuffer` or action
            sequences) and ``"expert"``.
        num_envs, parallel, progress, max_steps: as in :func:`evaluate`.
        video_dir, num_videos: rollout videos of the unmasked policy rows.
        baseline_trials: at most this many trials for the baseline rows (the first episodes
            of the same stream); ``None``: as many as the scene's cells. The untrained
            network costs as much per episode as the trained one and, on a task it cannot
            solve, plays every episode to the time limit: fewer trials make it cheap.

    Returns:
        One row per cell for the policy, then per scene one row per baseline (module
        docstring); trials of a row are those of its cell (the largest of a scene's cells
        for its baselines, capped by ``baseline_trials``).

    Raises:
        ValueError: an unknown baseline, or one whose input is missing.
    """
    unknown = [b for b in baselines if b not in BASELINES]
    if unknown:
        raise ValueError(f"baselines: got {unknown}, expected any of {list(BASELINES)}")
    if baseline_trials is not None and baseline_trials < 1:
        raise ValueError(f"baseline_trials: got {baseline_trials}, expected >= 1 or None")
    if "untrained" in baselines and untrained is None:
        raise ValueError(
            "baselines: 'untrained' needs untrained=<the network at its initial weights>"
        )
    if "blind" in baselines and demonstrations is None:
        raise ValueError(
            "baselines: 'blind' needs demonstrations=<a DemonstrationBuffer or action sequences>"
        )
    stream = eval_stream(seed)
    model = getattr(getattr(policy, "config", None), "model", None)
    rows: list[dict[str, Any]] = []
    scenes: dict[tuple, int] = {}
    for cell in cells:
        scenes[cell.scene] = max(scenes.get(cell.scene, 0), cell.trials)
        if policy is None:
            continue
        common = dict(
            task=cell.task,
            level=cell.level,
            split=cell.split,
            variant=cell.variant,
            num_trials=cell.trials,
            num_envs=num_envs,
            seed=stream,
            parallel=parallel,
            progress=progress,
            max_steps=max_steps,
        )
        videos = video_dir if cell.masked == "none" and num_videos else None
        result = evaluate(
            policy, masked_modality=cell.masked, video_dir=videos, num_videos=num_videos, **common
        )
        rows.append(_row(result, policy="trained", model=model, stream=stream))
    for (task, level, split, variant), trials in scenes.items():
        if baseline_trials is not None:
            trials = min(trials, baseline_trials)
        common = dict(
            task=task,
            level=level,
            split=split,
            variant=variant,
            num_trials=trials,
            num_envs=num_envs,
            seed=stream,
            parallel=parallel,
            progress=False,
            max_steps=max_steps,
        )
        for baseline in baselines:
            if baseline == "untrained":
                result = evaluate(untrained, **common)
                rows.append(_row(result, policy="untrained", model=model, stream=stream))
            elif baseline == "blind":
                result = blind_replay(demonstrations, **common)
                rows.append(_row(result, policy="blind", model=None, stream=stream))
            else:
                result = evaluate(
                    ExpertActor(),
                    env_kwargs={"expert": True, "render": False},
                    image_size=1,
                    num_points=1,
                    **common,
                )
                rows.append(_row(result, policy="expert", model=None, stream=stream))
    return rows


def write_results(path: str | os.PathLike, rows: Sequence[Mapping[str, Any]], **run: Any) -> Path:
    """Writes ``results.json``: the run's description (``run``: model, task, level, seed,
    preset, config, train summary, ...) and its ``rows``, atomically. The benchmark
    version is that of ``run["task"]``'s suite (the tabletop's without a known task)."""
    version = benchmark_version_of(str(run.get("task", "")))
    payload = {
        "format": RESULTS_FORMAT,
        "version": RESULTS_VERSION,
        "benchmark_version": BENCHMARK_VERSION if version is None else version,
        **run,
        "rows": list(rows),
    }
    json.dumps(payload)  # refuse what is not JSON before touching the file
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, payload)
    return Path(path)


def read_results(path: str | os.PathLike) -> dict[str, Any]:
    """Reads a ``results.json``; a file of another format or version is refused by name."""
    data = json.loads(Path(path).read_text())
    if data.get("format") != RESULTS_FORMAT or data.get("version") != RESULTS_VERSION:
        raise ValueError(
            f"{path}: format {data.get('format')!r} version {data.get('version')!r}, "
            f"expected {RESULTS_FORMAT!r} version {RESULTS_VERSION}"
        )
    return data
