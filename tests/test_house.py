"""House rules of the package's files: none over ~400 lines without a reason at its top.

A file of ``src/dipole_trl`` longer than :data:`LIMIT` lines holds one concern that reads
best whole, and says so: its module docstring has a line that begins ``Kept whole:``
followed by the reason. Otherwise it is split into files of one concern each.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "dipole_trl"

#: lines a file may have without a written reason
LIMIT = 400
#: what a long file's module docstring says, at the start of a line, before its reason
KEPT_WHOLE = "Kept whole:"

def _line_count(path: Path) -> int:
    return len(path.read_text().splitlines())


def _kept_whole(path: Path) -> bool:
    """Whether the module docstring has a ``Kept whole:`` line with a reason after it."""
    doc = ast.get_docstring(ast.parse(path.read_text(), filename=str(path))) or ""
    return any(
        line.strip().startswith(KEPT_WHOLE) and line.strip()[len(KEPT_WHOLE) :].strip()
        for line in doc.splitlines()
    )


def _long_files_without_reason() -> dict[str, int]:
    """``{path under src/dipole_trl: lines}`` of every long file without a written reason."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        lines = _line_count(path)
        if lines > LIMIT and not _kept_whole(path):
            out[path.relative_to(PACKAGE).as_posix()] = lines
    return out


def test_no_file_over_the_limit_without_a_reason_at_its_top():
    offenders = _long_files_without_reason()
    assert not offenders, (
        f"files of src/dipole_trl over {LIMIT} lines without a {KEPT_WHOLE!r} line in their "
        "module docstring (split each into files of one concern, or write why it reads best "
        "whole): " + ", ".join(f"{p} ({n} lines)" for p, n in sorted(offenders.items()))
    )


def test_the_check_reads_a_reason_and_refuses_an_empty_one(tmp_path):
    kept = tmp_path / "kept.py"
    kept.write_text('"""A module.\n\nKept whole: one class of one state.\n"""\n')
    bare = tmp_path / "bare.py"
    bare.write_text('"""A module.\n\nKept whole:\n"""\n')
    elsewhere = tmp_path / "elsewhere.py"
    elsewhere.write_text('"""A module."""\n\n# Kept whole: a comment is not the docstring\n')
    assert _kept_whole(kept)
    assert not _kept_whole(bare)
    assert not _kept_whole(elsewhere)
