"""The job's last stage: the trained policy evaluated, its results written in ``--out``.

:func:`evaluate` runs the library's evaluation suite (:mod:`dipole_trl.evaluation.suite`)
on the run's scene (:attr:`~dipole_trl.configs.run.TrainConfig.scene`: the task, level,
variant, observation sizes and seed the command line gave) and writes ``results.json``,
``results.md``, ``success.png``, ``videos/`` and, with held-out episodes,
``validation.png``. A dataset of no simulator gets its held-out figures only.
"""

from __future__ import annotations

from dipole_trl.atomic import write_text_atomic
from dipole_trl.checkpoint import build_policy
from dipole_trl.configs.policy import PolicyConfig
from dipole_trl.configs.run import TrainConfig
from dipole_trl.data import DemonstrationBuffer
from dipole_trl.evaluation import (
    RowStore,
    fingerprint,
    make_cases,
    plot_success,
    results_table,
    run_suite,
)
from dipole_trl.modules.baselines import pretrained_from
from dipole_trl.optim import EMA
from dipole_trl.results_schema import read_results, write_results
from dipole_trl.runtime import set_memory_format
from dipole_trl.train.job import Run
from dipole_trl.train.run_data import dataset_layout, simulator_of
from dipole_trl.train.validation import ValidationLog, plot_validation

__all__ = ["EVAL_ROWS_FILE", "evaluate"]

#: the rows of an evaluation in progress, in the run's ``--out``
EVAL_ROWS_FILE = "eval_rows.json"


def evaluate(
    cfg: TrainConfig,
    run: Run,
    *,
    policy_cfg: PolicyConfig,
    policy,
    ema: EMA,
    buffer: DemonstrationBuffer,
    stats: dict,
    summary: dict,
    validation: ValidationLog | None = None,
) -> dict:
    """The run's evaluation in simulation; writes ``results.json``, ``results.md``,
    ``success.png`` and ``videos/`` in ``run.out`` and returns the report.

    ``results.json`` also holds the held-out figures of ``validation`` (``"validation"``,
    plotted in ``validation.png``). A ``cfg.dataset`` that names no simulator of this
    library is not evaluated in one (the job says so once): its ``results.json`` holds
    the validation and no rows.

    The library's suite: the EMA weights on the training device, the masked rows
    (``cfg.eval_masked``, models reading both RGB and points), and the baselines (an
    untrained network of the same config and normalization, blind replay of ``buffer``'s
    demonstrations) on the same episodes (the seed rule of
    :mod:`dipole_trl.evaluation.suite`); with ``cfg.eval_raw`` the raw weights too.

    Each row is kept in ``eval_rows.json`` as it finishes
    (:class:`~dipole_trl.evaluation.row_store.RowStore`, fingerprinted by the weights
    evaluated and the demonstrations replayed): a run stopped during its evaluation and
    resumed plays only the rows it lacks. The file is removed once ``results.json`` is
    written.
    """
    held_out = validation.summary() if validation is not None else None
    if held_out is not None and held_out["history"]:
        plot_validation(held_out["history"], run.out / "validation.png")
    if simulator_of(cfg) is None:
        layout = dataset_layout(cfg)
        print(
            f"{cfg.dataset}: no simulation evaluation: the dataset ({layout.source}) names no "
            "simulator of this library (metadata.json info.task); its results are the "
            "held-out figures" + ("" if held_out else " (none: no episode held out)"),
            flush=True,
        )
        report = write_results(
            run.out / "results.json",
            [],
            benchmark_version=None,
            model=policy_cfg.model,
            task=None,
            level=None,
            seed=cfg.seed,
            preset=cfg.preset,
            dataset=cfg.dataset,
            pretrained=pretrained_from(policy),
            commit=run.commit,
            config=run.record,
            train=summary,
            validation=held_out,
        )
        write_text_atomic(
            run.out / "results.md",
            f"# {policy_cfg.model} on {cfg.dataset}\n\n{_validation_table(held_out)}\n",
        )
        return read_results(report)
    masked = ["none"]
    if cfg.eval_masked and policy_cfg.uses_rgb and policy_cfg.uses_points:
        masked += ["rgb", "point_cloud"]
    scene = cfg.scene  # the command line's scene; the cases play each of its eval splits
    cases = make_cases(scene, splits=cfg.eval_splits, masked=masked, trials=cfg.eval_trials)
    baselines = (["untrained"] if cfg.eval_untrained else []) + (
        ["blind"] if cfg.eval_blind else []
    )
    untrained = (
        build_policy(policy_cfg, seed=cfg.seed).to(run.device) if cfg.eval_untrained else None
    )
    if untrained is not None:
        untrained.set_normalization(stats)  # same action range: only the learning is missing
        set_memory_format(untrained, run.memory_format)
    # the sampler compiled once per policy (CUDA graphs on a GPU): a chunk is 100 U-Net calls
    compile_mode = cfg.compile_sampler
    if compile_mode == "auto":
        compile_mode = "reduce-overhead" if run.device.type == "cuda" else "off"
    if compile_mode != "off":
        for evaluated in (ema.module, untrained, policy if cfg.eval_raw else None):
            if evaluated is not None:
                evaluated.compile_sampler(mode=compile_mode)
    suite = dict(seed=scene.seed, num_envs=cfg.eval_envs, parallel=cfg.eval_parallel)
    demos = {k: getattr(cfg, k) for k in ("data_dir", "dataset", "num_demos", "seed", "task")}
    store = RowStore(
        run.out / EVAL_ROWS_FILE,
        fingerprint=fingerprint(ema.module, untrained, policy if cfg.eval_raw else None, demos),
    )
    rows = run_suite(
        ema.module.eval(),
        cases,
        baselines=baselines,
        untrained=untrained,
        demonstrations=buffer,
        video_dir=run.out / "videos",
        num_videos=cfg.num_videos,
        baseline_trials=cfg.eval_baseline_trials or None,
        store=store,
        **suite,
    )
    if cfg.eval_raw:
        raw = run_suite(
            policy.eval(),
            make_cases(scene, splits=cfg.eval_splits, trials=cfg.eval_trials),
            progress=False,
            store=RowStore(run.out / f"raw_{EVAL_ROWS_FILE}", fingerprint=store.fingerprint),
            **suite,
        )
        rows += [{**r, "policy": "trained_raw"} for r in raw]
    report = write_results(
        run.out / "results.json",
        rows,
        model=policy_cfg.model,
        task=cfg.task,
        level=cfg.level,
        seed=cfg.seed,
        preset=cfg.preset,
        pretrained=pretrained_from(policy),
        commit=run.commit,
        config=run.record,
        train=summary,
        **({"dataset": cfg.dataset} if cfg.dataset else {}),
        validation=held_out,
    )
    for name in (EVAL_ROWS_FILE, f"raw_{EVAL_ROWS_FILE}"):  # results.json holds them now
        (run.out / name).unlink(missing_ok=True)
    table = results_table(rows)
    title = f"# {policy_cfg.model} on {cfg.task} {cfg.level}"
    write_text_atomic(run.out / "results.md", f"{title}\n\n{table}\n")
    plot_success(rows, run.out / "success.png")
    print(table)
    return read_results(report)


def _validation_table(held_out: dict | None) -> str:
    """The held-out figures at every validated step, as a Markdown table."""
    if not held_out or not held_out["history"]:
        return "No episode was held out: no validation figures."
    names = [k for k in held_out["history"][0] if k != "step"]
    lines = [
        f"Held out: episodes {held_out['episodes']} ({held_out['plan'].get('val_rule', '')}), "
        f"{held_out['windows']} windows.",
        "",
        "| step | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for h in held_out["history"]:
        lines.append(f"| {h['step']} | " + " | ".join(f"{h[n]:.4g}" for n in names) + " |")
    return "\n".join(lines)

