"""The project as a user installs it: a wheel in a fresh venv, run from outside the checkout."""

from __future__ import annotations

import email
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _build_wheel(tmp: Path) -> Path:
    """A wheel of the checkout as it is now, built offline from a copy of its sources (the
    build leaves no ``build/`` or ``*.egg-info`` in the checkout)."""
    source = tmp / "source"
    shutil.copytree(ROOT / "src", source / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    wheels = tmp / "wheels"
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
           str(source), "-w", str(wheels)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    (wheel,) = wheels.glob("dipole_trl-*.whl")
    return wheel


def _requirements(wheel: Path) -> list[str]:
    """The wheel's dependencies, without its extras (what ``pip install dipole_trl`` pulls)."""
    with zipfile.ZipFile(wheel) as zf:
        (name,) = [n for n in zf.namelist() if n.endswith(".dist-info/METADATA")]
        requires = email.message_from_bytes(zf.read(name)).get_all("Requires-Dist") or []
    return [r for r in requires if "extra ==" not in r]


@pytest.mark.slow
def test_a_wheel_installed_in_a_fresh_venv_runs_a_smoke_grid_cell(tmp_path):
    from _torch_only_venv import make_venv

    from dipole_trl.experiments.results import load_results
    from dipole_trl.results_schema import read_results

    wheel = _build_wheel(tmp_path)
    # the dependencies of this interpreter, linked; the project itself from the wheel only
    requirements = _requirements(wheel)
    assert any(r.startswith("torchrl") for r in requirements), requirements
    python = make_venv(tmp_path / "venv", requirements)
    install = [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
               "--no-index", str(wheel)]  # fmt: skip
    proc = subprocess.run(install, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]

    elsewhere = tmp_path / "elsewhere"  # a cwd outside the checkout, no PYTHONPATH
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env |= {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    where = subprocess.run(
        [str(python), "-c", "import dipole_trl; print(dipole_trl.__file__)"],
        capture_output=True, text=True, cwd=elsewhere, env=env,
    )  # fmt: skip
    assert where.returncode == 0, where.stderr[-2000:]
    installed = Path(where.stdout.strip()).resolve()
    assert installed.is_relative_to((tmp_path / "venv").resolve()), installed
    assert not installed.is_relative_to(ROOT.resolve())

    grid = tmp_path / "grid"
    cmd = [str(python), "-m", "dipole_trl.experiments.grid", "--models", "dipole", "--tasks",
           "close_box", "--levels", "L0", "--seeds", "42", "--preset", "smoke", "--out", str(grid)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=elsewhere, env=env, timeout=1500)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    cells, skipped = load_results(grid)
    assert skipped == [] and len(cells) == 1, skipped
    (results,) = grid.rglob("results.json")
    report = read_results(results)
    assert (report["model"], report["task"], report["level"], report["seed"]) == (
        "dipole", "close_box", "L0", 42,
    )  # fmt: skip
    assert report["preset"] == "smoke" and report["rows"]
    assert report["commit"] is None  # an installed wheel: no git checkout to name
