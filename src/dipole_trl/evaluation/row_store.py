"""The rows an evaluation has finished, on disk, so that a stopped evaluation resumes at
the first row it lacks instead of replaying every row.

A LIBERO cell's evaluation plays six policy rows of 50 episodes of up to 280 steps: hours
on a CPU, longer than a scheduler's slot. :func:`~dipole_trl.evaluation.suite.run_suite`
given a :class:`RowStore` looks each row up before playing it and writes the store after
each row it plays (atomically: a stop between two rows loses nothing, a stop within a row
loses that row only).

A row is known by what decides its episodes: the policy's role (trained, untrained,
blind, expert), the scene (task, level, split, variant, the suite's options), the masking,
the trials, the episode stream, the batch (``num_envs``: the sampler's noise is drawn per
batch) and the step limit. The store also holds a **fingerprint** of what is evaluated
(:func:`fingerprint`: the weights of the trained and the untrained network and anything
else the caller names); a store of another fingerprint is set aside and the evaluation
starts over, so rows of other weights are never mixed into a table.

Examples:
    >>> import pathlib, tempfile
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "eval_rows.json"
    >>> store = RowStore(path, fingerprint="abc")
    >>> key = row_key("trained", ("close_box", "L1", "iid", None, ()), "none", 50, 7, 10, None)
    >>> store.get(key) is None
    True
    >>> store.put(key, {"successes": 30, "trials": 50})
    >>> RowStore(path, fingerprint="abc").get(key)
    {'successes': 30, 'trials': 50}
    >>> RowStore(path, fingerprint="other").get(key) is None  # doctest: +ELLIPSIS
    /.../eval_rows.json: rows of other weights; set aside as eval_rows.json.stale, starting over
    True
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from dipole_trl.atomic import write_json_atomic

__all__ = ["RowStore", "fingerprint", "row_key"]

#: the ``format`` field of a store file
ROWS_FORMAT = "dipole_trl.eval_rows"


def row_key(
    policy: str,
    scene: tuple,
    masked: str | None,
    trials: int,
    stream: int,
    num_envs: int,
    max_steps: int | None,
) -> str:
    """The name of one row: what decides its episodes (module docstring), as JSON."""
    task, level, split, variant, options = scene
    return json.dumps(
        [policy, task, level, split, variant, sorted(dict(options).items()), masked or "none",
         int(trials), int(stream), int(num_envs), max_steps],
        default=str,
    )  # fmt: skip


def fingerprint(*parts: Any) -> str:
    """A SHA-256 over ``parts``: modules (their ``state_dict`` tensors, in name order) and
    anything JSON can write. ``None`` parts count as ``null``.

    Examples:
        >>> import torch
        >>> a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
        >>> fingerprint(a, {"trials": 50}) == fingerprint(a, {"trials": 50})
        True
        >>> fingerprint(a) == fingerprint(b), fingerprint(a) == fingerprint(a, 1)
        (False, False)
    """
    digest = hashlib.sha256()
    for part in parts:
        state = getattr(part, "state_dict", None)
        if callable(state):
            for name, value in sorted(state().items()):
                digest.update(name.encode())
                tensor = value.detach().cpu().contiguous()
                digest.update(str((tuple(tensor.shape), tensor.dtype)).encode())
                digest.update(tensor.view(-1).view(dtype=torch.uint8).numpy().tobytes())
        else:
            digest.update(json.dumps(part, sort_keys=True, default=str).encode())
        digest.update(b"|")
    return digest.hexdigest()


class RowStore:
    """Finished rows by :func:`row_key`, read from and written to one JSON file.

    Args:
        path: the store's file (created at the first :meth:`put`).
        fingerprint: what is evaluated (:func:`fingerprint`); a file holding another
            fingerprint is renamed to ``<name>.stale`` (kept for a look, never read) and
            the store starts empty.

    Raises:
        ValueError: the file is not a store (it names the file and what it holds); it is
            left in place.
    """

    def __init__(self, path: str | os.PathLike, *, fingerprint: str) -> None:
        self.path = Path(path)
        self.fingerprint = fingerprint
        self._rows: dict[str, dict] = {}
        if not self.path.is_file():
            return
        try:
            data = json.loads(self.path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"{self.path}: not a JSON store of evaluation rows ({err})") from None
        if not isinstance(data, Mapping) or data.get("format") != ROWS_FORMAT:
            found = data.get("format") if isinstance(data, Mapping) else data
            raise ValueError(
                f"{self.path}: format is {found!r}, expected {ROWS_FORMAT!r} "
                "(an evaluation-row store)"
            )
        if data.get("fingerprint") != fingerprint:
            stale = self.path.with_name(self.path.name + ".stale")
            os.replace(self.path, stale)
            print(
                f"{self.path}: rows of other weights; set aside as {stale.name}, starting over",
                flush=True,
            )
            return
        self._rows = {str(k): dict(v) for k, v in data.get("rows", {}).items()}

    def get(self, key: str) -> dict | None:
        """The stored row of ``key`` (a copy), or ``None``."""
        row = self._rows.get(key)
        return None if row is None else dict(row)

    def put(self, key: str, row: Mapping[str, Any]) -> None:
        """Adds ``row`` under ``key`` and rewrites the file atomically."""
        self._rows[key] = dict(row)
        write_json_atomic(
            self.path,
            {"format": ROWS_FORMAT, "fingerprint": self.fingerprint, "rows": self._rows},
        )
