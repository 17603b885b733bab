"""A grid's ``results.json`` files as one table's input: read them all, check they were made alike.

One file per cell (model x task x level x seed), as the evaluation suite writes it, read
by :func:`dipole_trl.results_schema.read_run_results` (the schema, its one reader and its
refusals live there). A file that cannot be read or breaks the schema raises
:class:`~dipole_trl.results_schema.ResultsError` and :func:`load_results` skips it (the
grid re-runs that cell); :func:`check_consistent` refuses cells of different benchmark
versions, presets or training settings; :func:`check_seeds_alike` refuses to pool into one
row the seeds of a setting whose stored configurations differ in more than the seed
(:data:`SEED_FREE_FIELDS`). :mod:`dipole_trl.experiments.table_builders` aggregates what
this reads.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dipole_trl.results_schema import (
    SETTING_FIELDS,
    ResultsError,
    RunResults,
    read_results,
    read_run_results,
)

__all__ = [
    "SEED_FREE_FIELDS",
    "RECORD_ONLY_FIELDS",
    "load_results", "check_consistent", "check_seeds_alike"]

#: The fields of a run's stored ``config`` that may differ between the seeds pooled into
#: one row: the seed itself, where the run wrote (``out``) and found its demonstrations
#: (``data_dir``), how it entered its directory (``resume``, ``overwrite``), the machine it
#: found (``runtime``: device, card, library versions; the precision that ran is compared
#: for every cell, as ``train.precision``) and the episodes its seed's demonstrations gave
#: (``episode_plan``). Every other field, nested ones by their dotted name, must agree.
SEED_FREE_FIELDS = ("seed", "out", "data_dir", "resume", "overwrite", "runtime", "episode_plan")

#: The fields of a stored ``config`` that say how the run was carried out and change
#: nothing it learned or played: how many checkpoints it kept, how often and where it
#: logged, how many videos it recorded. Seeds that differ only in these pool too.
RECORD_ONLY_FIELDS = ("keep_checkpoints", "log_every", "logger", "wandb_online", "num_videos")

logger = logging.getLogger(__name__)


def load_results(
    root: str | os.PathLike, *more: str | os.PathLike
) -> tuple[list[RunResults], list[tuple[Path, str]]]:
    """Every ``root/**/results.json`` (and ``more/**/results.json``, to set several grids
    side by side): ``(cells, skipped)``, ``skipped = [(path, reason)]``.

    Raises:
        ValueError: two files describe the same cell (model, pretrained, task, level, seed).

    Examples:
        >>> import json, pathlib, tempfile
        >>> from dipole_trl.results_schema import RESULTS_FORMAT, RESULTS_VERSION
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> row = {"split": "iid", "policy": "trained", "successes": 9, "trials": 10,
        ...        "success_rate": 0.9}
        >>> cell = {"format": RESULTS_FORMAT, "version": RESULTS_VERSION,
        ...         "benchmark_version": 2, "preset": "quick", "model": "dipole",
        ...         "task": "close_box", "level": "L1", "seed": 42, "pretrained": None,
        ...         "rows": [row], "config": {"num_epochs": 24}}
        >>> _ = (root / "a").mkdir(), (root / "a" / "results.json").write_text(json.dumps(cell))
        >>> _ = (root / "b").mkdir(), (root / "b" / "results.json").write_text("{not json")
        >>> cells, skipped = load_results(root)
        >>> [(c.model, c.rows[0].successes, c.setting) for c in cells]
        [('dipole', 9, {'num_epochs': 24})]
        >>> [p.parent.name for p, _ in skipped]
        ['b']
    """
    roots = [Path(r) for r in (root, *more)]
    for r in roots:
        if not r.is_dir():
            raise FileNotFoundError(f"results directory {r} does not exist")
    cells, skipped, seen = [], [], {}
    for path in (p for r in roots for p in sorted(r.rglob("results.json"))):
        try:
            cell = read_run_results(path)
        except ResultsError as err:
            logger.warning("skipped %s", err)
            skipped.append((path, str(err)))
            continue
        key = (cell.label, cell.task_name, cell.level, cell.seed)
        if key in seen:
            raise ValueError(
                f"two results for the cell model={cell.label!r} task={cell.task_name!r} "
                f"level={cell.level!r} "
                f"seed={cell.seed}: {seen[key]} and {path}"
            )
        seen[key] = path
        cells.append(cell)
    return cells, skipped


def _version_field(task: str, level: str) -> str:
    """The name under which a cell's version is compared: each task and level has its own
    (a level's episodes can stay those of an earlier version, ``TabletopSim.LEVEL_SINCE``)."""
    return f"benchmark_version of task {task!r} at {level}"


def check_consistent(cells: Sequence[RunResults]) -> None:
    """Refuses cells of different ``benchmark_version`` (within a task and level: each has
    its own version), ``preset``, training setting (:data:`SETTING_FIELDS`, for the cells
    whose file records it) or the precision training ran at (``train.precision``); names
    the field."""
    recorded = [  # per cell: the fields it records, and its file
        (
            {_version_field(c.task, c.level): c.benchmark_version, "preset": c.preset}
            | {f"config.{k}": v for k, v in c.setting.items()}
            # "auto" precision is bf16 on some CPUs and fp32 on others: compare what ran
            | ({} if c.precision is None else {"train.precision": c.precision}),
            c.path,
        )
        for c in cells
    ]
    versions = sorted({_version_field(c.task, c.level) for c in cells})
    settings = (f"config.{n}" for n in SETTING_FIELDS)
    for name in (*versions, "preset", *settings, "train.precision"):
        values: dict[str, tuple[Any, Path]] = {}  # JSON spelling (lists hash) -> (value, a file)
        for fields, path in recorded:
            if name in fields:
                values.setdefault(json.dumps(fields[name]), (fields[name], path))
        if len(values) > 1:
            listing = "; ".join(f"{v!r} in {p}" for v, p in values.values())
            raise ValueError(
                f"results of different {name} cannot be mixed in one table: {listing}. "
                f"Point the command at a directory of one {name}."
            )


def _flat(config: Any, prefix: str = "config.") -> dict[str, str]:
    """``{dotted field: JSON spelling}`` of a stored config, :data:`SEED_FREE_FIELDS` and
    :data:`RECORD_ONLY_FIELDS` left out."""
    if not isinstance(config, dict):
        return {} if config is None else {prefix.rstrip("."): json.dumps(config)}
    out: dict[str, str] = {}
    for key, value in config.items():
        if prefix == "config." and key in SEED_FREE_FIELDS + RECORD_ONLY_FIELDS:
            continue
        if isinstance(value, dict):
            out |= _flat(value, f"{prefix}{key}.")
        else:
            out[f"{prefix}{key}"] = json.dumps(value, sort_keys=True)
    return out


def _as_written_today(config: Any) -> Any:
    """A stored run ``config`` in today's form, so that files written before a field
    existed compare with new ones: a :class:`~dipole_trl.configs.run.TrainConfig` field
    the file lacks reads as its default (a field is only ever added with the default that
    keeps the earlier behaviour), and the policy reads through
    :meth:`~dipole_trl.configs.policy.PolicyConfig.from_dict` (the older flat form's
    ``None`` options dropped, absent options at the model's defaults). A policy of a model
    this process does not register stays as stored."""
    if not isinstance(config, dict):
        return config
    from dataclasses import MISSING, fields

    from dipole_trl.configs.errors import ConfigError
    from dipole_trl.configs.policy import PolicyConfig
    from dipole_trl.configs.run import TrainConfig

    today = dict(config)
    for f in fields(TrainConfig):
        if f.name not in today and f.name != "policy" and f.default is not MISSING:
            today[f.name] = list(f.default) if isinstance(f.default, tuple) else f.default
    stored = today.get("policy")
    if isinstance(stored, dict):
        try:
            today["policy"] = PolicyConfig.from_dict(stored).to_dict()
        except ConfigError:  # a model this process does not register: compared as stored
            today["policy"] = stored
    return today


def check_seeds_alike(cells: Sequence[RunResults]) -> None:
    """Refuses to pool the seeds of one setting (model, pretrained, task, layout, level)
    whose stored ``config`` differs in anything but :data:`SEED_FREE_FIELDS` and
    :data:`RECORD_ONLY_FIELDS`; names the field, its values and the two files.

    Files written before a field existed read it at its default (``_as_written_today``).
    The ``precision`` asked for is compared as the precision that ran (``train.precision``,
    where both files record it): ``"auto"`` is fp32 on one CPU and bf16 on another.

    Raises:
        ValueError: the first differing field, in name order, of the first such pair.

    Examples:
        >>> import pathlib, tempfile
        >>> from dipole_trl.results_schema import write_results
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> row = {"split": "iid", "policy": "trained", "successes": 9, "trials": 10,
        ...        "success_rate": 0.9}
        >>> for seed, p in ((42, 0.2), (43, 0.1)):
        ...     _ = write_results(root / str(seed) / "results.json", [row], model="dipole",
        ...         task="close_box", level="L1", seed=seed, preset="quick", pretrained=None,
        ...         config={"seed": seed, "out": f"runs/{seed}", "policy": {"dropout_p": p}})
        >>> cells, _ = load_results(root)
        >>> check_seeds_alike(cells)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: the seeds 42 and 43 of dipole close_box L1 cannot be pooled into one row: config.policy.dropout_p is 0.2 in .../42/results.json and 0.1 in .../43/results.json; ...
    """
    groups: dict[tuple, list[RunResults]] = {}
    for c in cells:
        groups.setdefault((c.label, c.task_name, c.level), []).append(c)
    for (label, task, level), group in groups.items():
        if len(group) < 2:
            continue
        group = sorted(group, key=lambda c: c.seed)
        first = _flat(_as_written_today(read_results(group[0].path).get("config")))
        for other in group[1:]:
            theirs = _flat(_as_written_today(read_results(other.path).get("config")))
            if group[0].precision is not None and other.precision is not None:
                first["config.precision"] = json.dumps(group[0].precision)
                theirs["config.precision"] = json.dumps(other.precision)
            for name in sorted(first.keys() | theirs.keys()):
                if first.get(name) != theirs.get(name):
                    mine, its = first.get(name, "absent"), theirs.get(name, "absent")
                    raise ValueError(
                        f"the seeds {group[0].seed} and {other.seed} of {label} {task} {level} "
                        f"cannot be pooled into one row: {name} is {mine} in {group[0].path} "
                        f"and {its} in {other.path}; only the seed "
                        f"(and {', '.join(SEED_FREE_FIELDS[1:])}) may differ. Point the "
                        "command at cells of one setting."
                    )
