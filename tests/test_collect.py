"""Finished grid cells copied into a results tree (python -m dipole_trl.experiments.collect)."""

import json

import pytest

from dipole_trl.experiments.collect import collect, main
from dipole_trl.results_schema import write_results


def _cell(root, model, seed, *, finished=True, successes=30):
    cell = root / model / "pick_soup-L1" / f"seed{seed}"
    cell.mkdir(parents=True)
    (cell / "status.json").write_text(json.dumps({"state": "done" if finished else "running"}))
    (cell / "checkpoint.pt").write_bytes(b"weights")  # never copied
    if finished:
        row = {"split": "iid", "policy": "trained", "successes": successes, "trials": 50,
               "success_rate": successes / 50}  # fmt: skip
        write_results(cell / "results.json", [row], model=model, task="pick_soup", level="L1",
                      seed=seed, preset="quick", pretrained=None,
                      config={"seed": seed, "out": str(cell)})  # fmt: skip
    return cell


def test_finished_cells_are_copied_once_and_a_different_record_is_refused(tmp_path, capsys):
    src, dst = tmp_path / "runs", tmp_path / "results"
    done = _cell(src, "dipole", 43)
    _cell(src, "dipole_no_dropout", 43, finished=False)
    (src / "rgb_resnet18" / "pick_soup-L1" / "seed43").mkdir(parents=True)
    (src / "rgb_resnet18" / "pick_soup-L1" / "seed43" / "status.json").write_text("{}")
    (src / "rgb_resnet18" / "pick_soup-L1" / "seed43" / "results.json").write_text("{broken")
    # a dry run says what it would copy and copies nothing
    plan = collect(src, dst, dry_run=True)
    assert plan["copied"] == ["dipole/pick_soup-L1/seed43"] and not dst.exists()
    assert plan["unfinished"] == ["dipole_no_dropout/pick_soup-L1/seed43",
                                  "rgb_resnet18/pick_soup-L1/seed43"]  # fmt: skip
    assert main([str(src), str(dst)]) == 0
    copied = dst / "dipole" / "pick_soup-L1" / "seed43" / "results.json"
    assert copied.read_bytes() == (done / "results.json").read_bytes()
    assert sorted(p.name for p in dst.rglob("*") if p.is_file()) == ["results.json"]
    assert json.loads(capsys.readouterr().out)["copied"] == ["dipole/pick_soup-L1/seed43"]
    # called again after the next cell finished: the first is there, the new one copied
    _cell(src, "pc_dp3", 43)
    again = collect(src, dst)
    assert again["present"] == ["dipole/pick_soup-L1/seed43"]
    assert again["copied"] == ["pc_dp3/pick_soup-L1/seed43"]
    # a committed record that differs from the run's is refused by name; nothing copied
    _cell(src, "rgbd_resnet18", 43)
    copied.write_text(copied.read_text().replace('"successes": 30', '"successes": 31'))
    with pytest.raises(ValueError, match="holds another result of the cell dipole/pick_soup-L1"):
        collect(src, dst)
    assert not (dst / "rgbd_resnet18").exists()
    assert main([str(src), str(dst)]) == 2
    assert "dipole/pick_soup-L1/seed43" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="no grid directory"):
        collect(tmp_path / "nothing", dst)
