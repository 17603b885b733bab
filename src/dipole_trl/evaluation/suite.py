"""The evaluation suite: a list of cases -> result rows, for a policy and its baselines.

Both recipes, the benchmark's expert / blind table and the experiment grid call
:func:`run_suite`, so the same case and seed give the same row wherever it is run.

A **case** is ``(task, level, split, variant, masked, trials)`` (and the suite's own
options of its :class:`~dipole_trl.configs.scene.Scene`; :func:`make_cases` takes a scene
whole). For every case the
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

    task, level, split, variant     the case (variant None: the standard scenes)
    masked                          None, "rgb", "point_cloud" or "both"
    policy                          "trained", "untrained", "blind" or "expert"
    model                           the policy's model name (None for blind / expert)
    trials, successes, success_rate, mean_episode_length, seconds, stream

:func:`dipole_trl.results_schema.write_results` stores rows with the run's description
as ``results.json`` (``{"format": "dipole_trl.results", "version": 1, ..., "rows": [...]}``),
atomically; :func:`dipole_trl.results_schema.read_results` reads it back.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from dipole_trl.configs.scene import Scene, SceneOptions
from dipole_trl.envs.observation import EXPERT_ACTION_KEY
from dipole_trl.evaluation.blind import blind_replay
from dipole_trl.evaluation.batched_env import EVAL_STREAM_OFFSET
from dipole_trl.evaluation.rollout import evaluate
from dipole_trl.evaluation.row_store import RowStore, row_key
from dipole_trl.keys import ACTION_CHUNK_KEY

__all__ = [
    "BASELINES",
    "EvalCase",
    "EVAL_STREAM_OFFSET",
    "ExpertActor",
    "eval_stream",
    "make_cases",
    "run_suite",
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
class EvalCase:
    """One evaluation case: ``trials`` episodes of a task, level, split (and variant, and
    the suite's own options of its scene), with one modality masked (``"none"``: the full
    observation)."""

    task: str
    level: str = "L0"
    split: Literal["iid", "ood"] = "iid"
    variant: str | None = None
    masked: Masked = "none"
    trials: int = 100
    #: the suite's own options (:attr:`dipole_trl.configs.scene.Scene.options`)
    options: SceneOptions = ()

    @property
    def scene(self) -> tuple[str, str, str, str | None, SceneOptions]:
        """The episodes this case plays: ``(task, level, split, variant, options)``."""
        return self.task, self.level, self.split, self.variant, self.options


def make_cases(
    tasks: str | Sequence[str] | Scene,
    levels: str | Sequence[str] | None = None,
    *,
    splits: Sequence[str] = ("iid", "ood"),
    masked: Sequence[str] = ("none",),
    variants: Sequence[str | None] | None = None,
    trials: int = 100,
) -> list[EvalCase]:
    """The product of tasks x levels x variants x splits x maskings, in that order.

    ``tasks`` is a task name, several, or a :class:`~dipole_trl.configs.scene.Scene`: its
    task, level, variant and suite options (its split aside: ``splits`` are played);
    ``levels`` (default ``"L0"``) and ``variants`` (default ``(None,)``) then stay unset.

    Examples:
        >>> from dipole_trl.configs.scene import Scene
        >>> [(c.level, c.split, c.variant) for c in make_cases(
        ...     Scene("pick_soup", "L1", variant="shuffled"), trials=2)]
        [('L1', 'iid', 'shuffled'), ('L1', 'ood', 'shuffled')]
    """
    options: SceneOptions = ()
    if isinstance(tasks, Scene):
        if levels is not None or variants is not None:
            raise TypeError("make_cases(scene): the scene holds the level and the variant")
        scene = tasks
        tasks, levels, variants, options = [scene.task], [scene.level], [scene.variant], scene.options
    tasks = [tasks] if isinstance(tasks, str) else list(tasks)
    levels = ["L0"] if levels is None else [levels] if isinstance(levels, str) else list(levels)
    variants = (None,) if variants is None else variants
    return [
        EvalCase(t, lv, s, v, m, trials, options)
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


def _scene_kwargs(options: SceneOptions) -> dict[str, Any]:
    """The keyword of :func:`~dipole_trl.evaluation.batched_env.make_eval_env` that carries
    a scene's suite options to its envs (none: no keyword, the envs as they always were)."""
    return {"scene_options": options} if options else {}


def run_suite(
    policy: TensorDictModuleBase | None,
    cases: Sequence[EvalCase],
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
    store: RowStore | None = None,
) -> list[dict[str, Any]]:
    """Evaluates ``policy`` on every case and the baselines once per scene; returns the rows.

    Args:
        policy: a :class:`~dipole_trl.policy.DiffusionPolicy` (evaluated on the device it
            is on), or ``None`` to run baselines only (the benchmark table).
        cases: what to evaluate (:func:`make_cases`).

    Keyword Args:
        seed: the run's seed; episodes come from :func:`eval_stream` ``(seed)``.
        baselines: any of ``"untrained"`` (needs ``untrained``, the network with its
            initial weights and the trained one's normalization), ``"blind"`` (needs
            ``demonstrations``: a :class:`~dipole_trl.data.DemonstrationBuffer` or action
            sequences) and ``"expert"``.
        num_envs, parallel, progress, max_steps: as in :func:`evaluate`.
        video_dir, num_videos: rollout videos of the unmasked policy rows.
        baseline_trials: at most this many trials for the baseline rows (the first episodes
            of the same stream); ``None``: as many as the scene's cases. The untrained
            network costs as much per episode as the trained one and, on a task it cannot
            solve, plays every episode to the time limit: fewer trials make it cheap.
        store: the rows finished so far (:class:`~dipole_trl.evaluation.row_store.RowStore`,
            its fingerprint that of ``policy`` and ``untrained``): a row it holds is taken
            from it, not played; each row played is added to it. ``None``: every row played.

    Returns:
        One row per case for the policy, then per scene one row per baseline (module
        docstring); trials of a row are those of its case (the largest of a scene's cases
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
    for case in cases:
        scenes[case.scene] = max(scenes.get(case.scene, 0), case.trials)
        if policy is None:
            continue
        common = dict(
            task=case.task,
            level=case.level,
            split=case.split,
            variant=case.variant,
            env_kwargs=_scene_kwargs(case.options),
            num_trials=case.trials,
            num_envs=num_envs,
            seed=stream,
            parallel=parallel,
            progress=progress,
            max_steps=max_steps,
        )
        key = row_key("trained", case.scene, case.masked, case.trials, stream, num_envs, max_steps)
        if (done := _stored(store, key)) is not None:
            rows.append(done)
            continue
        videos = video_dir if case.masked == "none" and num_videos else None
        result = evaluate(
            policy, masked_modality=case.masked, video_dir=videos, num_videos=num_videos, **common
        )
        rows.append(_row(result, policy="trained", model=model, stream=stream))
        _keep(store, key, rows[-1])
    for (task, level, split, variant, options), trials in scenes.items():
        if baseline_trials is not None:
            trials = min(trials, baseline_trials)
        if options and "blind" in baselines:
            raise ValueError(
                f"baselines: 'blind' replays in envs without suite options; {task!r} has "
                f"{dict(options)}"
            )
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
            scene = (task, level, split, variant, options)
            key = row_key(baseline, scene, None, trials, stream, num_envs, max_steps)
            if (done := _stored(store, key)) is not None:
                rows.append(done)
                continue
            if baseline == "untrained":
                result = evaluate(untrained, env_kwargs=_scene_kwargs(options), **common)
                rows.append(_row(result, policy="untrained", model=model, stream=stream))
            elif baseline == "blind":
                result = blind_replay(demonstrations, **common)
                rows.append(_row(result, policy="blind", model=None, stream=stream))
            else:
                result = evaluate(
                    ExpertActor(),
                    env_kwargs={"expert": True, "render": False, **_scene_kwargs(options)},
                    image_size=1,
                    num_points=1,
                    **common,
                )
                rows.append(_row(result, policy="expert", model=None, stream=stream))
            _keep(store, key, rows[-1])
    return rows


def _stored(store: RowStore | None, key: str) -> dict | None:
    """The row ``store`` holds under ``key`` (said on stdout), or ``None``."""
    row = None if store is None else store.get(key)
    if row is not None:
        print(f"evaluation: row {key} taken from {store.path.name}", flush=True)
    return row


def _keep(store: RowStore | None, key: str, row: dict) -> None:
    if store is not None:
        store.put(key, row)
