"""Atomic file writes: a reader sees the old file or the new one, never a partial one.

Every file the library writes for others to read (checkpoints, dataset metadata, results,
tables, plots) goes through :func:`write_atomic`: the bytes go to a temporary file beside
the target, are flushed and fsynced, then ``os.replace``-d over it, and the directory is
fsynced so that the rename itself survives a crash. The file gets the mode any other file
of the process gets (``0o666`` less the umask), not ``mkstemp``'s private ``0o600``: results
and checkpoints on a shared file system stay readable to the team.

A process killed between ``mkstemp`` and ``os.replace`` leaves a ``.<name>.*.tmp`` file;
:func:`remove_stale_temporaries` clears them where the next run starts.

Examples:
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "out" / "results.json"
    >>> write_json_atomic(path, {"success": 0.5})
    >>> path.read_text()
    '{\\n "success": 0.5\\n}'
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

__all__ = [
    "file_mode",
    "remove_stale_temporaries",
    "write_atomic",
    "write_json_atomic",
    "write_text_atomic",
]

_TMP_SUFFIX = ".tmp"


def _umask() -> int:
    try:  # Linux: read it without changing it (os.umask would, for a moment, for every thread)
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode ``open()`` would give a new file: ``0o666`` less the process's umask."""
    return 0o666 & ~_umask()


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Removes the temporary files that killed :func:`write_atomic` calls left in ``directory``.

    Only ``.<name>.<random>.tmp`` files are touched (the names :func:`write_atomic` uses), in
    ``directory`` itself, not below. Call it where a process starts that owns the directory
    (a run's output, a dataset under its writer's lock): a temporary of a live writer
    elsewhere would be removed too. Returns the paths removed.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    removed = []
    for path in directory.glob(f".*{_TMP_SUFFIX}"):
        if path.is_file() and path.name.count(".") >= 3:
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def write_atomic(path: str | os.PathLike, write: Callable[[BinaryIO], Any]) -> Path:
    """Calls ``write(f)`` on a temporary binary file beside ``path``, then renames it over ``path``.

    Creates missing parent directories. On any error (or interruption) the temporary file
    is removed and ``path`` is left as it was. The file's mode follows the umask
    (:func:`file_mode`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=_TMP_SUFFIX, dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """``text`` (UTF-8) to ``path`` through :func:`write_atomic`."""
    return write_atomic(path, lambda f: f.write(text.encode()))


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """``obj`` as JSON (indent 1) to ``path`` through :func:`write_atomic`."""
    write_atomic(path, lambda f: f.write(json.dumps(obj, indent=1).encode()))
