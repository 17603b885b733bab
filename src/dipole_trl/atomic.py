"""Atomic file writes: a reader sees the old file or the new one, never a partial one.

Every file the library writes for others to read (checkpoints, dataset metadata, results,
tables, plots) goes through :func:`write_atomic`: the bytes go to a temporary file beside
the target, are flushed and fsynced, then ``os.replace``-d over it, and the directory is
fsynced so that the rename itself survives a crash.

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

__all__ = ["write_atomic", "write_json_atomic", "write_text_atomic"]


def write_atomic(path: str | os.PathLike, write: Callable[[BinaryIO], Any]) -> Path:
    """Calls ``write(f)`` on a temporary binary file beside ``path``, then renames it over ``path``.

    Creates missing parent directories. On any error (or interruption) the temporary file
    is removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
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
