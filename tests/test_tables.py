"""Tests of the tables command, from hand-written results.json fixtures with known answers."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dipole_trl.experiments.tables import (
    Rate,
    build_tables,
    coefficient_of_variation,
    load_results,
    main,
    render_markdown,
    wilson_interval,
)

Z = 1.959963984540054


def _wilson_by_roots(s: int, n: int) -> tuple[float, float]:
    # the Wilson bounds are the p solving (s/n - p)^2 = z^2 p (1 - p) / n
    ph = s / n
    roots = np.roots([n + Z**2, -(2 * n * ph + Z**2), n * ph**2])
    return float(min(roots.real)), float(max(roots.real))


def _row(split, policy, s, n=50, masked=None, variant=None):
    return {
        "split": split,
        "variant": variant,
        "masked": masked,
        "policy": policy,
        "successes": s,
        "trials": n,
        "success_rate": s / n,
    }


def _write(
    root,
    model,
    task,
    level,
    trained,
    *,
    untrained=(1, 0),
    blind=(3, 1),
    seed=42,
    pretrained=None,
    version=1,
    preset="quick",
    extra_rows=(),
    layout=None,
):
    # a run trained on a layout variant evaluates on it: its own rows carry that variant
    rows = [
        _row("iid", "trained", trained[0], variant=layout),
        _row("ood", "trained", trained[1], variant=layout),
        _row("iid", "untrained", untrained[0], variant=layout),
        _row("ood", "untrained", untrained[1], variant=layout),
        _row("iid", "blind", blind[0], variant=layout),
        _row("ood", "blind", blind[1], variant=layout),
        *extra_rows,
    ]
    data = {
        "format": "dipole_trl.results",
        "version": 1,
        "benchmark_version": version,
        "preset": preset,
        "model": model,
        "task": task,
        "level": level,
        "seed": seed,
        "pretrained": pretrained,
        "rows": rows,
    }
    if layout is not None:
        data["config"] = {"task": task, "variant": layout}
    where = task if layout is None else f"{task}-{layout}"
    path = root / f"{model}-{pretrained is not None}" / where / level / str(seed) / "results.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return path


@pytest.fixture
def grid(tmp_path):
    # close_box L0 and L1, pick_tomato L1; pc_dp3 lacks close_box L0,
    # dipole_no_dropout ran close_box only
    w = lambda *a, **k: _write(tmp_path, *a, **k)  # noqa: E731
    w(
        "dipole",
        "close_box",
        "L0",
        (45, 42),
        blind=(5, 2),
        extra_rows=[
            _row("iid", "trained", 50, masked="rgb"),
            _row("ood", "trained", 50, variant="unseen_region"),
        ],
    )
    w("dipole", "close_box", "L1", (40, 35))
    w("dipole", "pick_tomato", "L1", (12, 8), blind=(0, 0))
    w("rgb_resnet18", "close_box", "L0", (30, 20), blind=(5, 2))
    w("rgb_resnet18", "close_box", "L1", (12, 8))
    w("rgb_resnet18", "pick_tomato", "L1", (0, 0), blind=(0, 0))
    w("pc_dp3", "close_box", "L1", (30, 31))
    w("pc_dp3", "pick_tomato", "L1", (1, 0), blind=(0, 0))
    w("dipole_no_dropout", "close_box", "L1", (25, 20))
    return tmp_path


def _tables(root, **kw):
    cells, skipped = load_results(root)
    return (
        {t.title.split(" (")[0].split(":")[0]: t for t in build_tables(cells, **kw)},
        cells,
        skipped,
    )


def test_wilson_interval_matches_the_closed_form_roots():
    for s, n in [(12, 50), (0, 20), (20, 20), (1, 100), (57, 91)]:
        lo, hi = wilson_interval(s, n)
        want = _wilson_by_roots(s, n)
        assert lo == pytest.approx(max(0.0, want[0]), abs=1e-9)
        assert hi == pytest.approx(min(1.0, want[1]), abs=1e-9)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(3, 2)


def test_coefficient_of_variation_is_population_std_over_mean():
    v = [0.9, 0.3, 0.6]
    assert coefficient_of_variation(v) == pytest.approx(statistics.pstdev(v) / statistics.mean(v))
    assert coefficient_of_variation([0.5]) is None and coefficient_of_variation([0, 0]) is None


def test_cross_task_pools_levels_and_splits(grid):
    tables, cells, skipped = _tables(grid)
    assert len(cells) == 9 and skipped == []
    t = tables["Cross-task"]
    # dipole close_box: L0 45 + 42, L1 40 + 35 of 200; the masked and variant rows are left out
    assert t.values[("close_box", "dipole")] == Rate(162, 200)
    assert t.values[("pick_tomato", "pc_dp3")] == Rate(1, 100)
    assert t.values[("pick_tomato", "dipole_no_dropout")] is None
    row = next(r for r in t.rows if r[0] == "close_box")
    lo, hi = _wilson_by_roots(162, 200)
    assert row[t.columns.index("dipole")] == f"0.81 (162/200) [{lo:.2f}, {hi:.2f}]"
    # blind replay counted once per (task, level, seed): L0 5 + 2, L1 3 + 1 of 200
    assert row[t.columns.index("blind")].startswith("0.06 (11/200)")
    assert "DIPOLE 0.96" in row[-1] and "RGB_resnet18 0.35" in row[-1]
    untrained = t.rows[t.rows.index(row) + 1]
    assert untrained[0] == "↳ untrained" and untrained[t.columns.index("dipole")].startswith(
        "0.01 (2/200)"
    )
    tomato = next(r for r in t.rows if r[0] == "pick_tomato")
    assert tomato[t.columns.index("dipole_no_dropout")] == "missing"
    mean = t.rows[-1]
    assert mean[t.columns.index("dipole")] == f"{(162 / 200 + 20 / 100) / 2:.2f}"
    assert mean[t.columns.index("dipole_no_dropout")].startswith("missing")


def test_cross_level_and_dispersion(grid):
    tables, _, _ = _tables(grid)
    lv = tables["Cross-level"]
    # dipole L1: close_box 40 + 35, pick_tomato 12 + 8 of 200
    assert lv.values[("L1", "dipole")] == Rate(95, 200)
    assert lv.values[("L0", "pc_dp3")] is None
    assert any("different task sets" in n for n in lv.notes)
    d = tables["Relative dispersion"]
    tasks = [162 / 200, 20 / 100]
    assert d.values[("tasks", "dipole")] == pytest.approx(
        statistics.pstdev(tasks) / statistics.mean(tasks)
    )
    levels = [87 / 100, 95 / 200]
    assert d.values[("levels", "dipole")] == pytest.approx(
        statistics.pstdev(levels) / statistics.mean(levels)
    )
    assert d.values[("levels", "pc_dp3")] is None  # no L0 cell: missing, not 0
    row = next(r for r in d.rows if r[0] == "levels")
    assert row[d.columns.index("pc_dp3")].startswith("missing")
    assert any("population standard deviation" in n for n in d.notes)


def test_emergence_threshold(grid):
    tables, _, _ = _tables(grid, threshold=0.01)
    e = tables["Emergence"]
    assert [r[0] for r in e.rows] == ["pick_tomato L1"]  # rgb 0/100, pc_dp3 1/100 <= 0.01
    assert e.values[(("pick_tomato", "L1"), "dipole")] == Rate(20, 100)
    assert "DIPOLE 0.68" in e.rows[0][-1]
    tables, _, _ = _tables(grid, threshold=0.005)
    assert tables["Emergence"].rows == []


def test_ablation_layout_and_missing_cells(grid):
    tables, _, _ = _tables(grid)
    a = tables["Ablation"]
    assert a.columns[1:5] == ["L0 IID", "L0 OOD", "L1 IID", "L1 OOD"]
    names = [r[0] for r in a.rows]
    assert names[0::2][:7] == [
        "dipole",
        "dipole_no_residual",
        "dipole_no_dropout",
        "dipole_concat",
        "dipole_early_fusion",
        "rgb_resnet18",
        "pc_dp3",
    ]
    assert a.values[("dipole_no_dropout", ("L1", "iid"))] == Rate(25, 50)
    assert a.values[("pc_dp3", ("L0", "iid"))] is None
    pc = a.rows[names.index("pc_dp3")]
    assert pc[1] == "missing" and pc[3].startswith("0.60 (30/50)")
    no_residual = a.rows[names.index("dipole_no_residual")]
    assert no_residual[1:5] == ["missing"] * 4  # never ran: missing, never 0
    assert a.rows[names.index("dipole")][-1] == "1.00 / 0.97 / 0.94 / 0.95"
    assert a.rows[-1][0] == "blind replay" and a.rows[-1][1].startswith("0.10 (5/50)")


def test_pretrained_cells_are_their_own_column(grid):
    _write(grid, "rgbd_multimae", "close_box", "L1", (10, 10), pretrained="runs/mm/encoder.pt")
    _write(grid, "rgbd_multimae", "close_box", "L1", (5, 5))
    tables, _, _ = _tables(grid)
    cols = tables["Cross-task"].columns
    assert "rgbd_multimae" in cols and "rgbd_multimae (pretrained: encoder.pt)" in cols


def test_a_run_on_a_layout_variant_is_a_task_of_its_own(grid):
    # pick_tomato trained and evaluated on the shuffled layout: the same model, task,
    # level and seed as a cell of the task's own layout, not a duplicate of it
    _write(grid, "dipole", "pick_tomato", "L1", (30, 10), blind=(2, 0), layout="shuffled")
    _write(grid, "pc_dp3", "pick_tomato", "L1", (1, 0), blind=(2, 0), layout="shuffled")
    tables, cells, _ = _tables(grid)
    assert {c.task_name for c in cells} == {"close_box", "pick_tomato", "pick_tomato (shuffled)"}
    t = tables["Cross-task"]
    assert [r[0] for r in t.rows if r[0] != "↳ untrained"][:3] == [
        "close_box", "pick_tomato", "pick_tomato (shuffled)"
    ]
    assert t.values[("pick_tomato (shuffled)", "dipole")] == Rate(40, 100)
    assert t.values[("pick_tomato", "dipole")] == Rate(20, 100)  # unchanged by the new run
    # its blind replay is its own (2 + 0), not the task layout's (0 + 0)
    assert t.values[("pick_tomato (shuffled)", "blind")] == Rate(2, 100)
    row = next(r for r in t.rows if r[0] == "pick_tomato (shuffled)")
    assert row[-1] == "—"  # no paper number for a layout the paper does not have
    # a row of another variant inside a shuffled run is still left out
    _write(
        grid, "rgb_resnet18", "pick_tomato", "L1", (0, 0), blind=(2, 0), layout="shuffled",
        extra_rows=[_row("iid", "trained", 50, variant="scatter")],
    )
    tables, _, _ = _tables(grid)
    assert tables["Cross-task"].values[("pick_tomato (shuffled)", "rgb_resnet18")] == Rate(0, 100)
    # every unimodal model at or below 0.01 there: an emergence setting of its own
    assert ("pick_tomato (shuffled)", "L1") in {
        k[0] for k in tables["Emergence"].values
    }


def test_mixed_versions_and_presets_are_refused(grid):
    _write(grid, "rgb_resnet18", "stack_cube", "L1", (1, 1), version=1)
    _write(grid, "dipole", "stack_cube", "L1", (1, 1), version=2)
    cells, _ = load_results(grid)
    with pytest.raises(ValueError, match="benchmark_version of task 'stack_cube' at L1.*2 in"):
        build_tables(cells)
    (grid / "dipole-False" / "stack_cube" / "L1" / "42" / "results.json").unlink()
    (grid / "rgb_resnet18-False" / "stack_cube" / "L1" / "42" / "results.json").unlink()
    _write(grid, "dipole", "stack_cube", "L1", (1, 1), preset="paper")
    cells, _ = load_results(grid)
    with pytest.raises(ValueError, match="preset.*'paper'"):
        build_tables(cells)


def test_each_task_may_have_its_own_benchmark_version(grid):
    # the pick tasks moved to version 3 while close_box stayed at its version
    for model in ("dipole", "rgb_resnet18", "pc_dp3"):
        (grid / f"{model}-False" / "pick_tomato" / "L1" / "42" / "results.json").unlink()
        _write(grid, model, "pick_tomato", "L1", (1, 0), blind=(0, 0), version=3)
    cells, _ = load_results(grid)
    tables = build_tables(cells)
    text = render_markdown(tables, cells, [])
    assert "benchmark_version 1 (close_box L0), 1 (close_box L1), 3 (pick_tomato L1)" in text


def test_a_task_may_keep_an_earlier_version_at_a_level_the_new_one_left_alone(grid):
    # pick_soup L0 is version 4's, its L1 version 5's: the cross-level table sets them side
    # by side; an L1 cell of version 4 beside one of version 5 is still refused
    for model in ("dipole", "pc_dp3"):
        _write(grid, model, "pick_soup", "L0", (40, 10), blind=(4, 0), version=4)
        _write(grid, model, "pick_soup", "L1", (30, 5), blind=(4, 0), version=5)
    tables, _, _ = _tables(grid)
    # dipole L1: close_box 40 + 35, pick_tomato 12 + 8, pick_soup 30 + 5 of 300
    assert tables["Cross-level"].values[("L1", "dipole")] == Rate(130, 300)
    _write(grid, "rgb_resnet18", "pick_soup", "L1", (0, 0), blind=(4, 0), version=4)
    cells, _ = load_results(grid)
    with pytest.raises(ValueError, match="benchmark_version of task 'pick_soup' at L1"):
        build_tables(cells)


def test_duplicate_cell_is_refused(grid):
    path = _write(grid, "dipole", "close_box", "L1", (1, 1))
    copy = grid / "again" / "results.json"
    copy.parent.mkdir()
    copy.write_text(path.read_text())
    with pytest.raises(ValueError, match="two results for the cell"):
        load_results(grid)


def test_several_grids_make_one_set_of_tables_and_a_cell_in_two_is_refused(
    grid, tmp_path_factory
):
    other, tmp_path = tmp_path_factory.mktemp("other_grid"), tmp_path_factory.mktemp("out")
    _write(other, "dipole", "pick_soup", "L0", (40, 10), blind=(4, 0), version=4)
    out = tmp_path / "all.md"
    assert main([str(grid), str(other), "--out", str(out)]) == 0
    text = out.read_text()
    assert "Generated from 10 `results.json` cells" in text and "| pick_soup |" in text
    _write(other, "dipole", "close_box", "L1", (1, 1))  # grid has this cell already
    with pytest.raises(ValueError, match="two results for the cell model='dipole'"):
        load_results(grid, other)
    assert main([str(grid), str(other), "--out", str(tmp_path / "none.md")]) == 2


def test_corrupt_files_are_reported_and_skipped(grid, tmp_path):
    bad = grid / "broken" / "results.json"
    bad.parent.mkdir()
    bad.write_text('{"format": "dipole_trl.results", "rows": [')  # a killed writer
    wrong = _write(grid, "pc_dp3", "close_box", "L0", (10, 10))
    data = json.loads(wrong.read_text())
    data["rows"][0]["successes"] = 60  # more successes than trials
    wrong.write_text(json.dumps(data))
    cells, skipped = load_results(grid)
    assert len(cells) == 9
    reasons = {p: why for p, why in skipped}
    assert "not valid JSON" in reasons[bad]
    assert "successes / trials is 60/50" in reasons[wrong]
    out = tmp_path / "out" / "tables.md"
    assert main([str(grid), "--out", str(out)]) == 0
    text = out.read_text()
    assert "Skipped results.json" in text and "broken/results.json" in text


def test_command_writes_markdown_and_png(grid, tmp_path):
    out = tmp_path / "docs" / "grid.md"
    proc = subprocess.run(
        [sys.executable, "-m", "dipole_trl.experiments.tables", str(grid), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    for needle in (
        "Cross-task",
        "Cross-level",
        "Relative dispersion",
        "Emergence",
        "Ablation",
        "Wilson",
        "missing",
        "paper (RoboVerse, orientation only)",
        "![tables](grid.png)",
    ):
        assert needle in text
    assert (tmp_path / "docs" / "grid.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(proc.stdout.splitlines()[-1])["cells"] == 9


def test_command_refuses_mixed_presets_naming_the_field(grid, tmp_path):
    _write(grid, "dipole", "stack_cube", "L1", (1, 1), preset="paper")
    out = tmp_path / "t.md"
    assert main([str(grid), "--out", str(out)]) == 2
    assert not out.exists()


def test_reads_what_the_evaluation_suite_writes(tmp_path):
    # the suite's own writer and row layout: task / level / model in each row, an expert
    # row, a "both" masking, a blind row from blind_replay's dict
    from dipole_trl.results_schema import write_results

    def row(policy, split, s, n=20, masked=None, model="dipole"):
        return {
            "task": "close_box",
            "level": "L1",
            "split": split,
            "variant": None,
            "masked": masked,
            "trials": n,
            "successes": s,
            "success_rate": s / n,
            "mean_episode_length": 50.0,
            "seconds": 1.0,
            "policy": policy,
            "model": model,
            "stream": 2**31 + 42,
        }

    rows = [
        row("trained", "iid", 9),
        row("trained", "ood", 7),
        row("trained", "iid", 2, masked="both"),
        row("untrained", "iid", 0),
        row("blind", "iid", 1, model=None),
        row("expert", "iid", 20, model=None),
    ]
    write_results(
        tmp_path / "dipole" / "results.json",
        rows,
        model="dipole",
        task="close_box",
        level="L1",
        seed=42,
        preset="quick",
        pretrained=None,
        config={"model": "dipole"},
    )
    cells, skipped = load_results(tmp_path)
    assert skipped == [] and len(cells) == 1
    tables, _, _ = _tables(tmp_path)
    assert tables["Cross-task"].values[("close_box", "dipole")] == Rate(16, 40)
    assert tables["Cross-task"].values[("close_box", "blind")] == Rate(1, 20)
    bad = [dict(rows[0], level="L2")]
    write_results(
        tmp_path / "other" / "results.json",
        bad,
        model="pc_dp3",
        task="close_box",
        level="L1",
        seed=42,
        preset="quick",
        pretrained=None,
    )
    _, skipped = load_results(tmp_path)
    assert len(skipped) == 1 and "level is 'L2', but the cell is level 'L1'" in skipped[0][1]


def test_metaworld_table_is_iid_at_l0_beside_dp3s_published_numbers(tmp_path):
    # (iid, ood) successes of 50: the table reads only the IID rows (DP3's protocol)
    _write(tmp_path, "pc_dp3", "metaworld/box-close", "L0", (10, 40), blind=(5, 45))
    _write(
        tmp_path, "dipole", "metaworld/box-close", "L0", (20, 0), untrained=(2, 0), blind=(5, 45)
    )
    _write(tmp_path, "dipole", "metaworld/not-in-dp3", "L0", (1, 0))
    cells, _ = load_results(tmp_path)
    tables = build_tables(cells)
    table = next(t for t in tables if t.title.startswith("MetaWorld"))
    assert table.values[("metaworld/box-close", "pc_dp3")] == Rate(10, 50)
    assert table.values[("metaworld/box-close", "dipole")] == Rate(20, 50)
    assert table.values[("metaworld/box-close", "blind")] == Rate(5, 50)
    box = next(r for r in table.rows if r[0] == "metaworld/box-close")
    # DP3 Table XVIII: box-close 42 +- 3 (DP3), 30 +- 5 (Diffusion Policy), medium group
    assert box[1] == "medium" and box[-2:] == ["0.42 ± 0.03", "0.30 ± 0.05"]
    untrained = table.rows[table.rows.index(box) + 1]
    assert untrained[0] == "↳ untrained" and untrained[table.columns.index("dipole")].startswith(
        "0.04 (2/50)"
    )
    other = next(r for r in table.rows if r[0] == "metaworld/not-in-dp3")
    assert other[1] == "—" and other[-2:] == ["—", "—"]
    # the paper's (RoboVerse) average is over its own tasks: not shown beside MetaWorld ones
    cross = tables[0]
    assert cross.rows[-1][0] == "mean over tasks" and cross.rows[-1][-1] == "—"


def test_cells_trained_at_another_precision_are_refused(grid):
    # "auto" precision is bf16 on an AVX-512 BF16 CPU and fp32 on an AVX2 one: the same
    # grid command run on two machines gives cells that must not share a table
    for path in sorted(grid.rglob("results.json")):
        data = json.loads(path.read_text())
        data["train"] = {"steps": 4800, "precision": "fp32"}
        path.write_text(json.dumps(data))
    cells, _ = load_results(grid)
    assert {c.precision for c in cells} == {"fp32"}
    build_tables(cells)  # one precision: fine
    path = _write(grid, "dipole", "stack_cube", "L1", (1, 1))
    data = json.loads(path.read_text())
    data["train"] = {"steps": 4800, "precision": "bf16"}
    path.write_text(json.dumps(data))
    cells, _ = load_results(grid)
    with pytest.raises(ValueError, match=r"train\.precision.*'(bf16|fp32)'.*'(fp32|bf16)'"):
        build_tables(cells)
    # a file that does not say (older results) is compared on what it records
    del data["train"]
    path.write_text(json.dumps(data))
    cells, _ = load_results(grid)
    build_tables(cells)
    data["train"] = {"precision": 16}
    path.write_text(json.dumps(data))
    _, skipped = load_results(grid)
    assert any("train" in reason and "precision" in reason for _, reason in skipped)


def test_a_preset_with_other_flags_is_another_setting(grid):
    # a pick cell run as "quick" at 96 px is refused beside 64 px cells, naming the field
    for path in sorted(grid.rglob("results.json")):
        data = json.loads(path.read_text())
        data["config"] = {"num_epochs": 24, "policy": {"image_size": 64, "num_points": 256}}
        path.write_text(json.dumps(data))
    cells, _ = load_results(grid)
    build_tables(cells)  # one setting: fine
    path = _write(grid, "dipole", "stack_cube", "L1", (1, 1))
    data = json.loads(path.read_text())
    data["config"] = {"num_epochs": 48, "policy": {"image_size": 96, "num_points": 256}}
    path.write_text(json.dumps(data))
    cells, _ = load_results(grid)
    with pytest.raises(ValueError, match=r"config\.num_epochs.*24.*48"):
        build_tables(cells)
    data["config"]["num_epochs"] = 24
    path.write_text(json.dumps(data))
    cells, _ = load_results(grid)
    with pytest.raises(ValueError, match=r"config\.policy\.image_size.*64.*96"):
        build_tables(cells)
    # a training-time augmentation is part of the setting too
    data["config"]["policy"] = {"image_size": 64, "num_points": 256, "proprio_noise": 0.1}
    for other in sorted(grid.rglob("results.json")):
        if other != path:
            d = json.loads(other.read_text())
            d["config"]["policy"]["proprio_noise"] = 0.0
            other.write_text(json.dumps(d))
    path.write_text(json.dumps(data))
    cells, _ = load_results(grid)
    with pytest.raises(ValueError, match=r"config\.policy\.proprio_noise.*0\.0.*0\.1"):
        build_tables(cells)
    data["config"] = "not an object"
    path.write_text(json.dumps(data))
    cells, skipped = load_results(grid)
    assert [p for p, _ in skipped] == [path] and "config" in skipped[0][1]


# ------------------------------------------------------------------ seeds pooled into one row
T95_2 = 4.302652729749462  # Student's t, two-sided 95 %, 2 degrees of freedom (tables)


def _suite_row(split, policy, s, n=50, masked=None):
    return dict(
        split=split, variant=None, masked=masked, policy=policy, successes=s, trials=n,
        success_rate=s / n,
    )  # fmt: skip


def _suite_cell(root, model, task, level, trained, *, seed=42, untrained=(1, 0), blind=(3, 1),
                **policy):  # fmt: skip
    """One cell through the project's results writer, with a stored config as the training
    job writes it (its own ``out``, ``data_dir`` and ``seed``)."""
    from dipole_trl.results_schema import write_results

    out = root / model / f"{task.replace('/', '-')}-{level}" / f"seed{seed}"
    rows = [
        _suite_row("iid", "trained", trained[0]), _suite_row("ood", "trained", trained[1]),
        _suite_row("iid", "untrained", untrained[0]), _suite_row("ood", "untrained", untrained[1]),
        _suite_row("iid", "blind", blind[0]), _suite_row("ood", "blind", blind[1]),
        _suite_row("iid", "trained", trained[0] // 2, masked="rgb"),
    ]  # fmt: skip
    config = {
        "policy": {"model": model, "n_obs_steps": 1, "dropout_p": 0.2, **policy},
        "preset": "quick", "task": task, "level": level, "variant": None,
        "out": str(out), "data_dir": str(root / "data"), "seed": seed,
        "num_demos": 100, "num_epochs": 24, "lr": 0.001, "resume": True,
    }  # fmt: skip
    return write_results(
        out / "results.json", rows, model=model, task=task, level=level, seed=seed,
        preset="quick", pretrained=None, config=config, train={"steps": 4800, "precision": "fp32"},
    )  # fmt: skip


def _one_seed_grid(root):
    for model, cb0, cb1, pt1 in [
        ("dipole", (45, 42), (40, 35), (12, 8)),
        ("dipole_no_dropout", (44, 40), (25, 20), (14, 9)),
        ("rgb_resnet18", (30, 20), (12, 8), (0, 0)),
        ("pc_dp3", (38, 30), (30, 31), (1, 0)),
    ]:
        _suite_cell(root, model, "close_box", "L0", cb0, blind=(5, 2))
        _suite_cell(root, model, "close_box", "L1", cb1)
        _suite_cell(root, model, "pick_tomato", "L1", pt1, blind=(0, 0))
    _suite_cell(root, "pc_dp3", "metaworld/box-close", "L0", (10, 40), blind=(5, 45))
    return root


def _pooled_by_hand(counts):
    """The interval of the rates module's docstring, computed here from its definition:
    the Wilson interval of all trials (the roots of its quadratic) and the t-interval of
    the seeds' rates, added in quadrature on each side."""
    k = len(counts)
    rates = [s / n for s, n in counts]
    p = statistics.mean(rates)
    n = k * k / sum(1 / n for _, n in counts)
    roots = np.roots([n + Z**2, -(2 * n * p + Z**2), n * p**2])
    w_lo, w_hi = float(min(roots.real)), float(max(roots.real))
    h = T95_2 * statistics.stdev(rates) / np.sqrt(k)
    return p, (max(0.0, p - np.hypot(p - w_lo, h)), min(1.0, p + np.hypot(w_hi - p, h)))


def test_one_seed_gives_the_tables_of_before_seeds_were_pooled(tmp_path):
    # tests/artifacts/tables_one_seed.md was written by the tables before they pooled seeds
    from pathlib import Path

    from dipole_trl.experiments.tables import build_tables

    cells, skipped = load_results(_one_seed_grid(tmp_path))
    text = render_markdown(build_tables(cells), cells, skipped, plot="tables.png")
    expected = Path(__file__).parent / "artifacts" / "tables_one_seed.md"
    assert text == expected.read_text()
    assert "seeds" not in text.split("### Cross-task")[0]  # no pooled-seeds sentence


def test_three_seeds_are_pooled_into_one_row_with_the_stated_interval(tmp_path):
    from dipole_trl.experiments.tables import SeedsRate

    iid, ood = {42: 28, 43: 19, 44: 33}, {42: 20, 43: 12, 44: 25}
    for seed in (42, 43, 44):  # each seed: its own out, data_dir and seed in its config
        _suite_cell(tmp_path / f"call{seed}", "dipole", "close_box", "L1", (iid[seed], ood[seed]),
                    seed=seed)  # fmt: skip
        _suite_cell(tmp_path / f"call{seed}", "dipole_no_dropout", "close_box", "L1", (40, 38),
                    seed=seed)  # fmt: skip
    cells, skipped = load_results(tmp_path)
    assert skipped == [] and len(cells) == 6
    tables = {t.title.split(" (")[0].split(":")[0]: t for t in build_tables(cells)}
    # the ablation table: one row per model, one entry per (level, split): three seeds of 50
    entry = tables["Ablation"].values[("dipole", ("L1", "iid"))]
    assert isinstance(entry, SeedsRate)
    assert [(seed, r.successes, r.trials) for seed, r in entry.seeds] == [
        (42, 28, 50), (43, 19, 50), (44, 33, 50)
    ]  # fmt: skip
    p, (lo, hi) = _pooled_by_hand([(28, 50), (19, 50), (33, 50)])
    assert entry.rate == pytest.approx(p) and entry.interval == pytest.approx((lo, hi))
    assert entry.interval[0] < Rate(80, 150).interval[0]  # wider than the trials alone
    row = next(r for r in tables["Ablation"].rows if r[0] == "dipole")
    assert row[1] == f"{p:.2f} (seeds 42/43/44: 28/50, 19/50, 33/50) [{lo:.2f}, {hi:.2f}]"
    # the cross-task table pools each seed's IID and OOD trials, then the seeds
    task = tables["Cross-task"].values[("close_box", "dipole")]
    p, (lo, hi) = _pooled_by_hand([(iid[s] + ood[s], 100) for s in (42, 43, 44)])
    assert task.rate == pytest.approx(p) and task.interval == pytest.approx((lo, hi))
    # seeds that agree: the t-interval of their rates is 0, the Wilson interval of all trials
    agree = tables["Ablation"].values[("dipole_no_dropout", ("L1", "iid"))]
    assert agree.interval == pytest.approx(wilson_interval(120, 150))
    # blind replay is pooled per seed too, once per (task, level, seed)
    blind = tables["Cross-task"].values[("close_box", "blind")]
    assert [(s, r.successes, r.trials) for s, r in blind.seeds] == [(s, 4, 100) for s in iid]
    # the document says what a pooled entry is
    text = render_markdown(list(tables.values()), cells, [])
    assert "mean (seeds a/b/c: successes/trials of each) [lo, hi]" in text
    # a model whose settings ran different seeds gets a note (its seed's rate mixes cells)
    _suite_cell(tmp_path / "call42", "dipole", "close_box", "L0", (45, 45))
    cells, _ = load_results(tmp_path)
    notes = build_tables(cells)[0].notes
    assert any(n.startswith("dipole: its settings ran different seeds") and "close_box L0: 42;"
               in n and "close_box L1: 42, 43, 44" in n for n in notes)  # fmt: skip


def test_student_t_quantile_against_scipy():
    stats = pytest.importorskip("scipy.stats")
    from dipole_trl.experiments.rates import student_t_quantile

    for df in (1, 2, 3, 4, 5, 9, 30, 200):
        assert student_t_quantile(df) == pytest.approx(stats.t.ppf(0.975, df), rel=1e-12)
        assert student_t_quantile(df, 0.8) == pytest.approx(stats.t.ppf(0.9, df), rel=1e-12)
    with pytest.raises(ValueError, match="df"):
        student_t_quantile(0)


@pytest.mark.parametrize(
    ("field", "mine", "theirs"),
    [("dropout_p", 0.2, 0.0), ("dropout_keep_one", None, True), ("n_obs_steps", 1, 3)],
)
def test_seeds_that_differ_in_more_than_the_seed_are_refused_by_name(
    tmp_path, capsys, field, mine, theirs
):
    first = _suite_cell(tmp_path, "dipole", "close_box", "L1", (28, 20), seed=42,
                        **({} if mine is None else {field: mine}))  # fmt: skip
    _suite_cell(tmp_path, "dipole", "close_box", "L1", (19, 12), seed=43)
    other = _suite_cell(tmp_path, "dipole", "close_box", "L1", (33, 25), seed=44, **{field: theirs})
    cells, _ = load_results(tmp_path)
    with pytest.raises(ValueError) as err:
        build_tables(cells)
    message = str(err.value)
    assert f"config.policy.{field}" in message
    assert str(first) in message and str(other) in message
    if field == "n_obs_steps":  # a setting field: refused for the whole table, seeds or not
        assert "cannot be mixed in one table: 1 in" in message
    else:  # any other field of the config: refused where seeds are pooled
        # a field a file lacks (written before it existed) reads as its default
        shown = "false" if mine is None else json.dumps(mine)
        assert f"config.policy.{field} is {shown} in {first} and {json.dumps(theirs)} in {other}" in (
            message
        )
        assert "seeds 42 and 44 of dipole close_box L1 cannot be pooled into one row" in message
    # the command refuses too, naming the field, and writes nothing
    out = tmp_path / "t.md"
    assert main([str(tmp_path), "--out", str(out)]) == 2
    assert f"config.policy.{field}" in capsys.readouterr().err and not out.exists()


def test_seeds_of_another_model_or_setting_are_not_compared(tmp_path):
    # only the seeds of one (model, task, level) are pooled: other rows may differ freely
    _suite_cell(tmp_path, "dipole", "close_box", "L1", (28, 20), seed=42)
    _suite_cell(tmp_path, "dipole", "close_box", "L1", (19, 12), seed=43)
    _suite_cell(tmp_path, "dipole_no_dropout", "close_box", "L1", (40, 38), dropout_p=0.0)
    _suite_cell(tmp_path, "dipole", "close_box", "L0", (40, 38), dropout_keep_one=True)
    cells, _ = load_results(tmp_path)
    tables = build_tables(cells)
    assert tables[0].values[("close_box", "dipole_no_dropout")] == Rate(78, 100)


def test_docstring_examples_of_the_tables_modules():
    import doctest
    import importlib

    for name in ("rates", "results", "table_entries", "table_builders", "table_rendering",
                 "tables"):  # fmt: skip
        module = importlib.import_module(f"dipole_trl.experiments.{name}")
        failed, _ = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
        assert failed == 0, name


def test_a_libero_task_reads_the_papers_row_of_its_task(tmp_path):
    """The paper's pick tasks are LIBERO-Object's: a LIBERO row shows the paper's figures
    of that task (Table 1, orientation only), and no average of the paper's six tasks."""
    from dipole_trl.experiments.paper import PAPER_CROSS_TASK

    _write(tmp_path, "dipole", "libero/alphabet_soup", "L0", (40, 2), blind=(45, 1))
    _write(tmp_path, "pc_dp3", "libero/alphabet_soup", "L0", (30, 0), blind=(45, 1))
    tables, cells, _ = _tables(tmp_path)
    t = tables["Cross-task"]
    row = next(r for r in t.rows if r[0] == "libero/alphabet_soup")
    expected = PAPER_CROSS_TASK["pick_soup"]
    assert row[-1] == f"DIPOLE {expected['dipole']:.2f} · PointCloud_DP3 {expected['pc_dp3']:.2f}"
    assert t.values[("libero/alphabet_soup", "blind")] == Rate(46, 100)
    assert t.rows[-1][-1] == "—"  # the paper's mean is over its own six tasks


def test_a_committed_seed_pools_with_a_seed_the_job_writes_today(tmp_path):
    # the committed seed-42 cell of pick_soup L1 was written before the validation fields
    # and the per-model policy form existed, asked for precision "auto" (fp32 ran there),
    # and kept 3 checkpoints; a seed the job writes today with the same flags, precision
    # fp32 asked for and every checkpoint kept, pools with it
    import dataclasses

    from dipole_trl.results_schema import read_results, write_results
    from dipole_trl.train.job import parse_config

    root = Path(__file__).resolve().parents[1]
    committed = root / "results/tabletop/v5/pick_soup_L1/dipole/pick_soup-L1/seed42/results.json"
    old = read_results(committed)
    assert "val_every" not in old["config"] and old["config"]["precision"] == "auto"
    assert old["config"]["policy"]["vit_config"] is None  # the older flat form
    flags = ["--preset", "quick", "--model", "dipole", "--task", "pick_soup", "--level", "L1",
             "--eval-trials", "50", "--eval-baseline-trials", "20"]  # fmt: skip

    def today(seed, *more):
        cfg = parse_config([*flags, "--seed", str(seed), "--out", str(tmp_path / "o"), *more])
        return {**dataclasses.asdict(cfg), "policy": cfg.policy.to_dict()}

    def cell(root, seed, config, precision):
        rows = [_suite_row("iid", "trained", 20), _suite_row("ood", "trained", 5)]
        return write_results(
            root / "dipole" / "pick_soup-L1" / f"seed{seed}" / "results.json", rows,
            model="dipole", task="pick_soup", level="L1", seed=seed, preset="quick",
            pretrained=None, config=config, train={"steps": 4800, "precision": precision},
        )  # fmt: skip

    cell(tmp_path / "a", 42, old["config"], old["train"]["precision"])
    cell(tmp_path / "a", 43, today(43, "--precision", "fp32", "--keep-checkpoints", "0"), "fp32")
    cells, _ = load_results(tmp_path / "a")
    tables = {t.title.split(" (")[0].split(":")[0]: t for t in build_tables(cells)}
    pooled = tables["Cross-task"].values[("pick_soup", "dipole")]
    assert [(s, r.successes) for s, r in pooled.seeds] == [(42, 25), (43, 25)]
    # what is learned still has to agree: another weight decay is refused by name
    cell(tmp_path / "b", 42, old["config"], "fp32")
    cell(tmp_path / "b", 43, today(43, "--precision", "fp32", "--weight-decay", "0.5"), "fp32")
    cells, _ = load_results(tmp_path / "b")
    with pytest.raises(ValueError, match=r"config\.weight_decay is 1e-06 in .* and 0\.5 in"):
        build_tables(cells)
    # and so does the precision that ran, whatever was asked for
    cell(tmp_path / "c", 42, old["config"], "fp32")
    cell(tmp_path / "c", 43, today(43), "bf16")
    cells, _ = load_results(tmp_path / "c")
    with pytest.raises(ValueError, match="train.precision"):
        build_tables(cells)
