"""Atomic writes: a failed write leaves the old file and no temporary file behind."""

import doctest
import json

import pytest
import torch

import dipole_trl.atomic
from dipole_trl.atomic import write_atomic, write_json_atomic, write_text_atomic
from dipole_trl.checkpoint import save_atomic


def test_write_replaces_and_creates_parents(tmp_path):
    path = tmp_path / "a" / "b" / "results.json"
    write_json_atomic(path, {"x": 1})
    write_json_atomic(path, {"x": 2})
    assert json.loads(path.read_text()) == {"x": 2}
    assert sorted(p.name for p in path.parent.iterdir()) == ["results.json"]


def test_failed_write_keeps_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "table.md"
    write_text_atomic(path, "old")

    def half_then_fail(f):
        f.write(b"partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomic(path, half_then_fail)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["table.md"]


def test_checkpoint_save_goes_through_it(tmp_path):
    path = save_atomic(tmp_path / "ckpt.pt", {"w": torch.arange(3)})
    assert torch.equal(torch.load(path, weights_only=True)["w"], torch.arange(3))
    with pytest.raises((AttributeError, TypeError)):
        save_atomic(path, {"bad": lambda: None})  # not picklable: the old file stays
    assert torch.equal(torch.load(path, weights_only=True)["w"], torch.arange(3))
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]


def test_docstring_example_runs():
    failed, attempted = doctest.testmod(dipole_trl.atomic)
    assert attempted > 0 and failed == 0


def test_written_files_follow_the_umask_like_any_other_file(tmp_path):
    import os

    old = os.umask(0o022)
    try:
        write_json_atomic(tmp_path / "results.json", {"x": 1})
        save_atomic(tmp_path / "ckpt.pt", {"w": torch.zeros(1)})
        (tmp_path / "plain.txt").write_text("x")
        os.umask(0o007)
        write_text_atomic(tmp_path / "team.md", "x")
    finally:
        os.umask(old)
    mode = {p.name: p.stat().st_mode & 0o777 for p in tmp_path.iterdir()}
    assert mode == {"results.json": 0o644, "ckpt.pt": 0o644, "plain.txt": 0o644, "team.md": 0o660}


def test_stale_temporaries_of_a_killed_write_are_removed(tmp_path):
    from dipole_trl.atomic import remove_stale_temporaries

    write_json_atomic(tmp_path / "metadata.json", {"x": 1})
    stale = [tmp_path / ".metadata.json.ab12cd.tmp", tmp_path / ".step_00000005.pt.x9y.tmp"]
    for path in stale:
        path.write_bytes(b"partial")
    (tmp_path / "notes.tmp").write_text("a user's file")  # not a name write_atomic uses
    assert sorted(remove_stale_temporaries(tmp_path)) == sorted(stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metadata.json", "notes.tmp"]
