"""Tests of bench/gpu.sh and bench/bench_gpu.py: the reduced form runs on the CPU and writes every row."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # ~30 s on 2 cores
@pytest.mark.skipif(sys.platform == "win32", reason="a bash script")
def test_reduced_run_writes_every_required_row(tmp_path):
    # from a venv holding torch, torchvision, tensordict and torchrl only: a bare GPU
    # machine plus the wheels gpu.sh ships (no MuJoCo, gymnasium, tyro, timm or tqdm)
    from _torch_only_venv import make_torch_only_venv

    python = make_torch_only_venv(tmp_path / "venv")
    probe = "import importlib.util as u; print([m for m in ('mujoco', 'gymnasium', 'tyro') if u.find_spec(m)])"
    assert subprocess.run([str(python), "-c", probe], capture_output=True, text=True).stdout.strip() == "[]"
    out = tmp_path / "gpu"
    env = {
        **os.environ,
        "PYTHON": str(python),
        "OMP_NUM_THREADS": "1",
        "PYTHONPATH": str(ROOT / "src"),
    }
    proc = subprocess.run(
        ["bash", str(ROOT / "bench" / "gpu.sh"), str(out), "--cpu-reduced"],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    table = (out / "gpu_bench.md").read_text()
    written = json.loads((out / "gpu_bench.json").read_text())
    rows, required = written["rows"], written["required"]  # the rows every run must write
    assert "REDUCED" in table and (out / "gpu_bench.log").is_file()
    assert not [r for r in rows if r["measurement"] == "error"], table
    assert len(required) == 8 and "paper training step, batch 128" in required
    for label in required:
        measured = [r for r in rows if r["measurement"] == label]
        assert measured, f"no row {label!r} in\n{table}"
        assert all(r["value"] and "skipped" not in r["value"] for r in measured), label
        assert f"| {label} |" in table
    # eager and compiled chunks, both batches, both samplers
    chunks = [r for r in rows if r["measurement"].startswith("chunk ")]
    assert len(chunks) == 8 and {r["compiled"] for r in chunks} == {None, "default"}
    assert {r["batch"] for r in chunks} == {1, 2}
    assert all(r["seconds"] > 0 for r in chunks)
