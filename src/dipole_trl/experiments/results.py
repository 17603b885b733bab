"""The ``results.json`` schema of one grid cell: reading it, validating it, and checking
that the cells of one table were made alike.

One file per cell (model x task x level x seed), as the evaluation suite writes it; the
fields are in ``docs/experiments.md``. A file that cannot be read or breaks the schema
raises :class:`ResultsError` and :func:`load_results` skips it (the grid re-runs that
cell); :func:`check_consistent` refuses cells of different benchmark versions, presets
or training settings. :mod:`dipole_trl.experiments.tables` aggregates what this reads.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "RESULTS_FORMAT",
    "RESULTS_VERSION",
    "SPLITS",
    "POLICIES",
    "MASKED",
    "SETTING_FIELDS",
    "ResultsError",
    "Row",
    "Cell",
    "read_cell",
    "load_results",
    "check_consistent",
]

logger = logging.getLogger(__name__)

RESULTS_FORMAT = "dipole_trl.results"
RESULTS_VERSION = 1
SPLITS = ("iid", "ood")
POLICIES = ("trained", "untrained", "blind", "expert")  # expert rows are read, not tabulated
MASKED = (None, "none", "rgb", "point_cloud", "both")  # "none" is read as None
#: The training setting every cell of one table shares, beyond the preset's name: the
#: recipe's ``config`` fields (``policy.`` ones from its policy config). A preset run with
#: ``--image-size 96`` is another setting, even though its ``preset`` still reads "quick".
SETTING_FIELDS = (
    "num_demos",
    "dart_noise",
    "dart_steps",
    "batch_size",
    "num_epochs",
    "steps_per_epoch",
    "lr",
    "policy.image_size",
    "policy.num_points",
    "policy.n_obs_steps",
    "policy.horizon",
    "policy.n_action_steps",
    "policy.crop_size",
    "policy.proprio_noise",
)


class ResultsError(ValueError):
    """A ``results.json`` that cannot be read or breaks the schema (the cell is skipped)."""


@dataclass(frozen=True)
class Row:
    split: str
    variant: str | None
    masked: str | None
    policy: str
    successes: int
    trials: int


@dataclass(frozen=True)
class Cell:
    """One ``results.json``: a (model, task, level, seed) run and its evaluation rows."""

    path: Path
    benchmark_version: Any
    preset: str
    model: str
    task: str
    level: str
    seed: int
    pretrained: str | None
    rows: tuple[Row, ...] = field(repr=False)
    #: ``{field: value}`` of :data:`SETTING_FIELDS` from the file's ``config`` (empty without one)
    setting: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def label(self) -> str:
        """The column of this cell: the model, plus where its encoder was pretrained."""
        if self.pretrained is None:
            return self.model
        return f"{self.model} (pretrained: {Path(str(self.pretrained)).name})"


def _require(obj: dict, key: str, types, where: str, allow_none: bool = False):
    if key not in obj:
        raise ResultsError(f"{where}: missing field {key!r}")
    value = obj[key]
    if value is None and allow_none:
        return None
    if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise ResultsError(f"{where}: field {key!r} is {value!r}, expected {types}")
    if not isinstance(value, types):
        raise ResultsError(
            f"{where}: field {key!r} is {value!r} ({type(value).__name__}), expected {types}"
        )
    return value


def read_cell(path: str | os.PathLike) -> Cell:
    """Reads one ``results.json`` and checks it against the schema.

    Raises:
        ResultsError: not valid JSON, another format or version, or a field missing or
            of the wrong type or value (the message names the file, row and field).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ResultsError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(data, dict):
        raise ResultsError(f"{path}: top level is {type(data).__name__}, expected an object")
    if data.get("format") != RESULTS_FORMAT:
        raise ResultsError(f"{path}: format is {data.get('format')!r}, expected {RESULTS_FORMAT!r}")
    if data.get("version") != RESULTS_VERSION:
        raise ResultsError(
            f"{path}: version is {data.get('version')!r}, expected {RESULTS_VERSION}"
        )
    where = str(path)
    head = dict(
        benchmark_version=_require(data, "benchmark_version", (int, str), where),
        preset=_require(data, "preset", str, where, allow_none=True),
        model=_require(data, "model", str, where),
        task=_require(data, "task", str, where),
        level=_require(data, "level", str, where),
        seed=_require(data, "seed", int, where),
        pretrained=_require(data, "pretrained", str, where, allow_none=True),
    )
    raw_rows = _require(data, "rows", list, where)
    rows = []
    for i, r in enumerate(raw_rows):
        at = f"{path}: rows[{i}]"
        if not isinstance(r, dict):
            raise ResultsError(f"{at} is {type(r).__name__}, expected an object")
        split = _require(r, "split", str, at)
        policy = _require(r, "policy", str, at)
        # the evaluation suite's rows also carry task / level / model; absent masked or
        # variant mean none
        masked = _require({"masked": None, **r}, "masked", str, at, allow_none=True)
        variant = _require({"variant": None, **r}, "variant", str, at, allow_none=True)
        for name in ("task", "level"):
            if name in r and r[name] != head[name]:
                raise ResultsError(
                    f"{at}: {name} is {r[name]!r}, but the cell is {name} {head[name]!r}"
                )
        s = _require(r, "successes", int, at)
        n = _require(r, "trials", int, at)
        rate = _require(r, "success_rate", (int, float), at)
        if split not in SPLITS:
            raise ResultsError(f"{at}: split is {split!r}, expected one of {SPLITS}")
        if policy not in POLICIES:
            raise ResultsError(f"{at}: policy is {policy!r}, expected one of {POLICIES}")
        if masked not in MASKED:
            raise ResultsError(f"{at}: masked is {masked!r}, expected one of {MASKED}")
        if n <= 0 or not 0 <= s <= n:
            raise ResultsError(
                f"{at}: successes / trials is {s}/{n}, expected 0 <= successes <= trials, trials > 0"
            )
        if abs(rate - s / n) > 1e-6:
            raise ResultsError(
                f"{at}: success_rate is {rate}, but successes / trials = {s}/{n} = {s / n:.6f}"
            )
        rows.append(Row(split, variant, None if masked == "none" else masked, policy, s, n))
    return Cell(path=path, rows=tuple(rows), setting=_setting(data.get("config"), where), **head)


def _setting(config: Any, where: str) -> dict[str, Any]:
    if config is None:
        return {}
    if not isinstance(config, dict):
        raise ResultsError(
            f"{where}: field 'config' is {type(config).__name__}, expected an object"
        )
    out = {}
    for name in SETTING_FIELDS:
        value: Any = config
        for part in name.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        if value is not None:
            out[name] = value
    return out


def load_results(root: str | os.PathLike) -> tuple[list[Cell], list[tuple[Path, str]]]:
    """Every ``root/**/results.json``: ``(cells, skipped)``, ``skipped = [(path, reason)]``.

    Raises:
        ValueError: two files describe the same cell (model, pretrained, task, level, seed).

    Examples:
        >>> import json, pathlib, tempfile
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
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"results directory {root} does not exist")
    cells, skipped, seen = [], [], {}
    for path in sorted(root.rglob("results.json")):
        try:
            cell = read_cell(path)
        except ResultsError as err:
            logger.warning("skipped %s", err)
            skipped.append((path, str(err)))
            continue
        key = (cell.label, cell.task, cell.level, cell.seed)
        if key in seen:
            raise ValueError(
                f"two results for the cell model={cell.label!r} task={cell.task!r} level={cell.level!r} "
                f"seed={cell.seed}: {seen[key]} and {path}"
            )
        seen[key] = path
        cells.append(cell)
    return cells, skipped


def _version_field(task: str) -> str:
    """The name under which a cell's version is compared: each task has its own."""
    return f"benchmark_version of task {task!r}"


def check_consistent(cells: Sequence[Cell]) -> None:
    """Refuses cells of different ``benchmark_version`` (within a task: each task has its
    own version), ``preset`` or training setting (:data:`SETTING_FIELDS`, for the cells
    whose file records it); names the field."""
    recorded = [  # per cell: the fields it records, and its file
        (
            {_version_field(c.task): c.benchmark_version, "preset": c.preset}
            | {f"config.{k}": v for k, v in c.setting.items()},
            c.path,
        )
        for c in cells
    ]
    versions = sorted({_version_field(c.task) for c in cells})
    for name in (*versions, "preset", *(f"config.{n}" for n in SETTING_FIELDS)):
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
