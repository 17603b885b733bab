"""The ``results.json`` schema: its one writer and its one reader, below evaluation and experiments.

A training run's evaluation (:func:`dipole_trl.evaluation.run_suite` rows) is stored as one
``results.json`` (the fields are in ``docs/experiments.md``)::

    {"format": "dipole_trl.results", "version": 1, "benchmark_version": 2,
     "model", "task", "level", "seed", "preset", "pretrained", "config", ...,
     "rows": [{"split", "variant", "masked", "policy", "successes", "trials",
               "success_rate", ...}, ...]}

* :func:`write_results` writes it (atomically), stamped with the format, the version and
  the benchmark version of the run's task, with no absolute path of the machine
  (:func:`relative_paths`: the run's videos and ``config.out`` relative to the file's
  directory, other paths relative to the working directory where they lie under it);
* :func:`read_results` is the one reader: every ``results.json`` that dipole_trl reads
  goes through it, and it refuses, by name, a file that is not JSON, not an object, or of
  another format or version (:class:`ResultsError`);
* :func:`read_run_results` reads one through :func:`read_results` and checks it against
  the tables' schema (the run's fields, every row's counts and names), as a
  :class:`RunResults`.

:mod:`dipole_trl.evaluation` (the suite writes the file) and :mod:`dipole_trl.experiments`
(the grid tells a finished run by it, the tables aggregate it) both import this module;
it imports neither.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dipole_trl.atomic import write_json_atomic
from dipole_trl.envs.make import benchmark_version_of
from dipole_trl.envs.tabletop import BENCHMARK_VERSION

__all__ = [
    "RESULTS_FORMAT",
    "RESULTS_VERSION",
    "SPLITS",
    "POLICIES",
    "MASKED",
    "SETTING_FIELDS",
    "ResultsError",
    "Row",
    "RunResults",
    "read_results",
    "read_run_results",
    "relative_paths",
    "task_name",
    "write_results",
]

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
    """A ``results.json`` that cannot be read or breaks the schema (the tables skip it, the
    grid runs its cell again)."""


@dataclass(frozen=True)
class Row:
    """One evaluation row of a ``results.json``, as the tables read it (other fields aside)."""

    split: str
    variant: str | None
    masked: str | None
    policy: str
    successes: int
    trials: int


def task_name(task: str, layout: str | None) -> str:
    """The task as the tables name it: ``pick_soup``, or ``pick_soup (shuffled)`` for a run
    trained and evaluated on a layout variant (another benchmark setting).

    Examples:
        >>> task_name("pick_soup", "shuffled")
        'pick_soup (shuffled)'
    """
    return task if layout is None else f"{task} ({layout})"


@dataclass(frozen=True)
class RunResults:
    """One ``results.json`` read against the tables' schema: a (model, task, level, seed)
    training run and its evaluation rows (a cell of an experiment grid)."""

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
    #: the layout variant the run trained on (``config.variant``, e.g. ``"shuffled"``); its
    #: rows of that variant are its own rows. ``None``: the task's own layout.
    layout: str | None = None
    #: the precision training ran at (``train.precision``: ``"fp32"`` or ``"bf16"``), which
    #: ``precision="auto"`` resolves per machine; ``None`` where the file does not say
    precision: str | None = field(default=None, compare=False)

    @property
    def task_name(self) -> str:
        """The task as the tables name it (:func:`task_name`)."""
        return task_name(self.task, self.layout)

    @property
    def label(self) -> str:
        """The column of this run: the model, plus where its encoder was pretrained."""
        if self.pretrained is None:
            return self.model
        return f"{self.model} (pretrained: {Path(str(self.pretrained)).name})"


def write_results(path: str | os.PathLike, rows: Sequence[Mapping[str, Any]], **run: Any) -> Path:
    """Writes ``results.json``: the run's description (``run``: model, task, level, seed,
    preset, config, train summary, ...) and its ``rows``, atomically. The benchmark
    version is that of ``run["task"]``'s suite (the tabletop's without a known task).
    Every absolute path in the payload is stored relative (:func:`relative_paths`), so
    that a committed ``results.json`` names nothing of the machine that made it.

    Raises:
        TypeError: the payload is not JSON (nothing is written).
    """
    version = benchmark_version_of(str(run.get("task", "")), run.get("level"))
    payload = {
        "format": RESULTS_FORMAT,
        "version": RESULTS_VERSION,
        "benchmark_version": BENCHMARK_VERSION if version is None else version,
        **run,
        "rows": list(rows),
    }
    payload = relative_paths(payload, Path(path).absolute().parent)
    json.dumps(payload)  # refuse what is not JSON before touching the file
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, payload)
    return Path(path)


def relative_paths(
    obj: Any, directory: str | os.PathLike, cwd: str | os.PathLike | None = None
) -> Any:
    """``obj`` (JSON values) with every absolute path made relative: a path under
    ``directory`` (the ``results.json``'s, i.e. the run directory: its videos, ``config.out``)
    relative to it, another under ``cwd`` (default: the working directory) relative to that
    (as the user typed ``--data-dir runs/data``), any other as given. A path is a string
    that starts with ``/``; nothing else is touched.

    Examples:
        >>> stored = relative_paths(
        ...     {"out": "/r/run", "videos": ["/r/run/videos/ep1.mp4"], "data_dir": "/r/data",
        ...      "other": "/elsewhere", "task": "close_box"},
        ...     "/r/run", cwd="/r")
        >>> stored["out"], stored["videos"], stored["data_dir"]
        ('.', ['videos/ep1.mp4'], 'data')
        >>> stored["other"], stored["task"]
        ('/elsewhere', 'close_box')
    """
    bases = [os.path.normpath(os.fspath(directory))]
    bases.append(os.path.normpath(os.fspath(os.getcwd() if cwd is None else cwd)))

    def convert(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: convert(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [convert(v) for v in value]
        if isinstance(value, str) and value.startswith("/"):
            norm = os.path.normpath(value)
            for base in bases:
                if base != "/" and os.path.commonpath([norm, base]) == base:
                    return Path(os.path.relpath(norm, base)).as_posix()
        return value

    return convert(obj)


def read_results(path: str | os.PathLike) -> dict[str, Any]:
    """Reads a ``results.json`` as stored: the one reader of the file.

    Raises:
        ResultsError: the file cannot be read or is not valid JSON, its top level is not
            an object, or it is of another format or version (each named, with the file).

    Examples:
        >>> import pathlib, tempfile
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "results.json"
        >>> _ = path.write_text('{"format": "other", "version": 1}')
        >>> read_results(path)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        dipole_trl.results_schema.ResultsError: .../results.json: format 'other', expected 'dipole_trl.results'
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ResultsError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(data, dict):
        raise ResultsError(f"{path}: top level is {type(data).__name__}, expected an object")
    if data.get("format") != RESULTS_FORMAT:
        raise ResultsError(f"{path}: format {data.get('format')!r}, expected {RESULTS_FORMAT!r}")
    if data.get("version") != RESULTS_VERSION:
        raise ResultsError(f"{path}: version {data.get('version')!r}, expected {RESULTS_VERSION}")
    return data


def read_run_results(path: str | os.PathLike) -> RunResults:
    """Reads one ``results.json`` (:func:`read_results`) and checks it against the tables'
    schema: the run's fields and every row's (module docstring).

    Raises:
        ResultsError: :func:`read_results`' refusals, or a field missing or of the wrong
            type or value (the message names the file, row and field).
    """
    path = Path(path)
    data = read_results(path)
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
    config = data.get("config")
    layout = _require(
        {"variant": None, **config} if isinstance(config, dict) else {"variant": None},
        "variant", str, f"{where}: config", allow_none=True,
    )
    train = data.get("train")
    precision = _require(
        {"precision": None, **train} if isinstance(train, dict) else {"precision": None},
        "precision", str, f"{where}: train", allow_none=True,
    )
    return RunResults(
        path=path, rows=tuple(rows), setting=_setting(config, where), layout=layout,
        precision=precision, **head,
    )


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
