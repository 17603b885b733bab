"""The results.json schema: one writer, one reader with named refusals, read by every user."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dipole_trl import results_schema
from dipole_trl.results_schema import (
    RESULTS_FORMAT,
    RESULTS_VERSION,
    ResultsError,
    read_results,
    read_run_results,
    write_results,
)

ROW = {
    "task": "close_box",
    "level": "L1",
    "split": "ood",
    "variant": None,
    "masked": None,
    "policy": "trained",
    "model": "dipole",
    "trials": 4,
    "successes": 3,
    "success_rate": 0.75,
    "seconds": 1.5,
}
RUN = dict(model="dipole", task="close_box", level="L1", seed=7, preset="smoke", pretrained=None)


def test_what_is_written_reads_back_as_stored_and_as_typed(tmp_path):
    path = write_results(tmp_path / "run" / "results.json", [ROW], **RUN, config={"lr": 1e-4})
    data = read_results(path)
    assert (data["format"], data["version"]) == (RESULTS_FORMAT, RESULTS_VERSION)
    assert data["rows"] == [ROW] and data["config"] == {"lr": 1e-4}
    run = read_run_results(path)
    assert (run.model, run.task, run.level, run.seed, run.preset) == (
        "dipole",
        "close_box",
        "L1",
        7,
        "smoke",
    )
    ((split, variant, masked, policy, s, n),) = [
        (r.split, r.variant, r.masked, r.policy, r.successes, r.trials) for r in run.rows
    ]
    assert (split, variant, masked, policy, s, n) == ("ood", None, None, "trained", 3, 4)
    assert run.setting == {"lr": 1e-4}


def test_a_payload_that_is_not_json_is_refused_before_the_file_is_touched(tmp_path):
    path = tmp_path / "results.json"
    with pytest.raises(TypeError):
        write_results(path, [ROW], **RUN, config={"device": object()})
    assert not path.exists()


@pytest.mark.parametrize(
    "text, said",
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "top level is list, expected an object"),
        ('{"format": "other", "version": 1}', "format 'other', expected 'dipole_trl.results'"),
        ('{"format": "dipole_trl.results", "version": 9}', "version 9, expected 1"),
    ],
)
def test_the_reader_refuses_by_name(tmp_path, text, said):
    path = tmp_path / "results.json"
    path.write_text(text)
    with pytest.raises(ResultsError, match=said) as err:
        read_results(path)
    assert str(path) in str(err.value)
    with pytest.raises(ResultsError, match=said):  # the typed reader refuses the same way
        read_run_results(path)


def test_the_typed_reader_names_the_row_and_field(tmp_path):
    bad = {**ROW, "successes": 5}
    path = write_results(tmp_path / "results.json", [bad], **RUN)
    with pytest.raises(ResultsError, match=r"rows\[0\]: successes / trials is 5/4"):
        read_run_results(path)
    missing = {k: v for k, v in RUN.items() if k != "task"}
    path = write_results(tmp_path / "other.json", [ROW], **missing)
    with pytest.raises(ResultsError, match="missing field 'task'"):
        read_run_results(path)


def test_the_evaluation_the_grid_and_the_tables_read_through_the_one_reader(tmp_path, monkeypatch):
    from dipole_trl import evaluation
    from dipole_trl.experiments.grid import GridCell, cell_is_done
    from dipole_trl.experiments.results import load_results

    cell = GridCell("dipole", "close_box", "L1", 7)
    write_results(cell.directory(tmp_path) / "results.json", [ROW], **RUN)
    read = []
    original = results_schema.read_results

    def counted(path):
        read.append(path)
        return original(path)

    monkeypatch.setattr(results_schema, "read_results", counted)
    assert evaluation.read_results is original  # re-exported, not a second reader
    assert cell_is_done(cell, tmp_path, "smoke")
    (run,), skipped = load_results(tmp_path)
    assert run.seed == 7 and skipped == []
    assert len(read) == 2  # the grid's check, then the tables' directory scan
    assert json.loads((cell.directory(tmp_path) / "results.json").read_text())["rows"] == [ROW]


def _absolute_strings(obj, where=""):
    """Every string of a JSON value that starts with ``/``, with where it is."""
    if isinstance(obj, dict):
        return [s for k, v in obj.items() for s in _absolute_strings(v, f"{where}.{k}")]
    if isinstance(obj, list):
        return [s for i, v in enumerate(obj) for s in _absolute_strings(v, f"{where}[{i}]")]
    return [(where, obj)] if isinstance(obj, str) and obj.startswith("/") else []


def test_a_written_results_json_names_no_absolute_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "runs" / "grid" / "dipole" / "close_box-L1" / "seed7"
    row = {**ROW, "videos": [str(out / "videos" / "close_box_L1_ood_none_ep000.mp4")]}
    config = {"out": str(out), "data_dir": str(tmp_path / "runs" / "grid" / "data"), "lr": 1e-4}
    path = write_results(out / "results.json", [row], **RUN, config=config)
    data = read_results(path)
    assert _absolute_strings(data) == []
    assert data["rows"][0]["videos"] == ["videos/close_box_L1_ood_none_ep000.mp4"]
    assert (data["config"]["out"], data["config"]["data_dir"]) == (".", "runs/grid/data")
    assert (path.parent / data["rows"][0]["videos"][0]).parent == out / "videos"
    assert read_run_results(path).setting == {"lr": 1e-4}


def test_no_committed_result_holds_an_absolute_path():
    root = Path(__file__).resolve().parents[1] / "results"
    files = sorted(root.rglob("*.json"))
    assert files, f"no JSON under {root}"
    found = [
        (str(p.relative_to(root)), where, s)
        for p in files
        for where, s in _absolute_strings(json.loads(p.read_text()))
    ]
    assert found == []
