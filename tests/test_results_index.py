"""The results index: generated from the files, refuses a wrong file by name, never stale."""

from __future__ import annotations

from pathlib import Path

import pytest

from dipole_trl.experiments.index import find_grids, main, render_index
from dipole_trl.results_schema import ResultsError, write_results

REPO = Path(__file__).resolve().parents[1]


def _row(split, policy, successes, trials):
    return {"split": split, "policy": policy, "successes": successes, "trials": trials,
            "success_rate": successes / trials}


def _cell(root, grid, model, task="close_box", level="L1", seed=42, version=None):
    version = version or "v3"
    cell = root / "tabletop" / version / grid / model / f"{task}-{level}" / f"seed{seed}"
    rows = [_row("iid", "trained", 9, 50), _row("iid", "untrained", 0, 20)]
    return write_results(cell / "results.json", rows, model=model, task=task, level=level,
                         seed=seed, preset="quick", pretrained=None)


def _index_rows(text):
    return [line for line in text.splitlines() if line.startswith("| tabletop | v")]


def test_the_index_lists_each_grid_and_a_cell_added_shows_up(tmp_path):
    _cell(tmp_path, "close_box_L1", "dipole")
    (tmp_path / "tabletop" / "v3" / "close_box_L1" / "tables.md").write_text("# tables\n")
    (row,) = _index_rows(render_index(tmp_path))
    grid = "tabletop/v3/close_box_L1"
    assert row.startswith(f"| tabletop | v3 | [`close_box_L1`]({grid}/) | `dipole` |")
    assert f"| 1 | `quick` | 50; baselines 20 | [tables]({grid}/tables.md) |" in row

    _cell(tmp_path, "close_box_L1", "pc_dp3", seed=7)
    (grid,) = find_grids(tmp_path)
    assert (grid.models, grid.seeds, grid.cells) == (("dipole", "pc_dp3"), (7, 42), 2)
    (row,) = _index_rows(render_index(tmp_path))
    assert "`dipole`, `pc_dp3` | `close_box` | `L1` | 7, 42 | 2 |" in row

    out = tmp_path / "README.md"
    assert main([str(tmp_path), "--out", str(out)]) == 0
    assert out.read_text() == render_index(tmp_path)


def test_a_wrong_file_is_refused_naming_it(tmp_path, capsys):
    _cell(tmp_path, "close_box_L1", "dipole")
    bad = tmp_path / "tabletop" / "v3" / "close_box_L1" / "pc_dp3" / "close_box-L1" / "seed42"
    bad.mkdir(parents=True)
    (bad / "results.json").write_text("{not json")
    with pytest.raises(ResultsError, match="not valid JSON") as err:
        render_index(tmp_path)
    assert str(bad / "results.json") in str(err.value)
    out = tmp_path / "README.md"
    assert main([str(tmp_path), "--out", str(out)]) == 2
    assert str(bad / "results.json") in capsys.readouterr().err and not out.exists()


def test_a_file_in_the_wrong_place_is_refused_naming_it(tmp_path):
    misplaced = _cell(tmp_path, "close_box_L1", "dipole", version="v5")  # close_box L1 is v3
    with pytest.raises(ResultsError, match="benchmark_version 3, but the file is under v5") as err:
        find_grids(tmp_path)
    assert str(misplaced) in str(err.value)


def test_the_committed_index_is_the_one_the_files_generate():
    committed = (REPO / "results" / "README.md").read_text()
    assert render_index(REPO / "results") == committed, (
        "results/README.md is stale: run python -m dipole_trl.experiments.index results "
        "--out results/README.md"
    )
