"""The layers of ``src/dipole_trl`` point one way: every import goes down a floor.

Each part of the package (a top-level module or a subpackage) stands on a floor
(``docs/architecture.md`` draws them). Every ``dipole_trl`` import of every module,
at module level, inside ``if TYPE_CHECKING:`` and inside functions alike, is read with
``ast`` and must name a part on a lower floor, or the importing part itself: no import
points up or sideways, and none hides inside a function to dodge a cycle.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "dipole_trl"

#: Floor of each part, bottom-up. A part imports only parts on lower floors.
FLOORS: dict[str, int] = {
    # the ground floor: the data layout, atomic writes, pixel / camera geometry, the run's
    # device and MuJoCo's headless default; they import nothing of dipole_trl
    "keys": 0,
    "atomic": 0,
    "geometry": 0,
    "runtime": 0,
    "headless": 0,
    # the configuration layer (torch-free: the model registry of encoder option classes,
    # the policy's and the training run's configs), TorchRL transforms, training helpers
    "configs": 1,
    "transforms": 1,
    "optim": 1,
    # plain networks (tensors in / out) with each model's encoder builder, the simulated
    # benchmarks
    "modules": 2,
    "envs": 2,
    # the results.json schema (below evaluation and experiments)
    "results_schema": 3,
    # the policy as a TensorDict module, the episode executor that runs one (history and
    # chunk execution, under the evaluation and the robot runner), demonstrations
    "policy": 4,
    "executor": 4,
    "data": 4,
    # the loss, checkpoints, the evaluation suite
    "objectives": 5,
    "checkpoint": 5,
    "evaluation": 5,
    # encoder pretraining, deployment, the questions asked of a trained policy
    "pretrain": 6,
    "deploy": 6,
    "diagnostics": 6,
    # the training job (its run's data and held-out validation inside it), then the
    # experiment grid and tables that run and read it
    "train": 7,
    "experiments": 8,
}
#: What no part may import, whatever the floors say: the rules the architecture is about.
FORBIDDEN: dict[str, set[str]] = {
    **{ground: set(FLOORS) - {ground} for ground, f in FLOORS.items() if f == 0},
    "configs": set(FLOORS) - {"keys", "configs"},  # options only: no networks, no envs
    "modules": {"transforms", "evaluation", "experiments", "deploy", "train"},
    "transforms": {"modules"},
    "evaluation": {"experiments"},
    "results_schema": {"evaluation", "experiments"},
}
#: ``(importer, imported)`` pairs allowed upward, each for a reason said here (none today).
TYPE_ONLY: set[tuple[str, str]] = set()
#: What the configuration layer may import from outside the standard library: nothing.
TORCH_FREE = (
    "dipole_trl.configs.encoders",
    "dipole_trl.configs.parts",
    "dipole_trl.configs.policy",
    "dipole_trl.configs.run",
    "dipole_trl.configs.scene",
)


@dataclass(frozen=True)
class Import:
    module: str  # the importing module, e.g. "dipole_trl.modules.ponder"
    target: str  # the imported module, e.g. "dipole_trl.geometry"
    line: int
    where: str  # "module", "function" or "TYPE_CHECKING"

    @property
    def at(self) -> str:
        return f"{self.module}:{self.line} ({self.where}-level) imports {self.target}"


def _module_name(path: Path, src: Path = SRC) -> str:
    parts = path.relative_to(src).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(name: str, src: Path = SRC) -> bool:
    base = src.joinpath(*name.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _targets(
    node: ast.Import | ast.ImportFrom, module: str, is_package: bool, src: Path
) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:  # relative: resolved against the importing module's package
        package = module.split(".")[: len(module.split(".")) - node.level + is_package]
        base = ".".join(package + ([node.module] if node.module else []))
    # ``from dipole_trl import keys`` imports the submodule dipole_trl.keys
    names = [
        f"{base}.{a.name}" if _is_module(f"{base}.{a.name}", src) else base for a in node.names
    ]
    return list(dict.fromkeys(names))


def _imports_of(path: Path, src: Path = SRC) -> list[Import]:
    module, tree = _module_name(path, src), ast.parse(path.read_text(), filename=str(path))
    found: list[Import] = []

    def visit(node: ast.AST, where: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import | ast.ImportFrom):
                for target in _targets(child, module, path.name == "__init__.py", src):
                    if target == "dipole_trl" or target.startswith("dipole_trl."):
                        found.append(Import(module, target, child.lineno, where))
            inner = where
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                inner = "function"
            elif isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                inner = "TYPE_CHECKING" if where == "module" else where
            visit(child, inner)

    visit(tree, "module")
    return found


def _part(name: str) -> str | None:
    """``dipole_trl.envs.metaworld.sim`` -> ``envs``; the package face ``dipole_trl`` -> None."""
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else None


ALL_IMPORTS = [imp for path in sorted(PACKAGE.rglob("*.py")) for imp in _imports_of(path)]


def test_the_reader_sees_every_kind_of_import():
    """The parser finds what it must judge: a function-level and a TYPE_CHECKING import."""
    kinds = {(imp.module, imp.target, imp.where) for imp in ALL_IMPORTS}
    assert ("dipole_trl.modules.builders", "dipole_trl.configs.policy", "TYPE_CHECKING") in kinds
    assert ("dipole_trl.experiments.grid", "dipole_trl.train", "function") in kinds
    assert ("dipole_trl.modules.ponder", "dipole_trl.geometry", "module") in kinds
    assert len(ALL_IMPORTS) > 150


def test_every_part_of_the_package_has_a_floor():
    parts = {_part(_module_name(p)) for p in PACKAGE.rglob("*.py")} - {None}
    missing = sorted(parts - set(FLOORS))
    assert not missing, f"parts without a floor: {missing}; place them in FLOORS (and the docs)"


def _upward(imports: list[Import]) -> list[str]:
    bad = []
    for imp in imports:
        src, dst = _part(imp.module), _part(imp.target)
        if src is None or dst is None or src == dst:
            # the package face imports what it shows; ``import dipole_trl`` runs no code that
            # importing any submodule has not already run (the data writer reads __version__)
            continue
        if FLOORS[dst] >= FLOORS[src] and (src, dst) not in TYPE_ONLY:
            bad.append(f"{imp.at}: {src} (floor {FLOORS[src]}) -> {dst} (floor {FLOORS[dst]})")
        elif (src, dst) in TYPE_ONLY and imp.where != "TYPE_CHECKING":
            bad.append(f"{imp.at}: {src} -> {dst} is allowed for annotations only")
    return bad


def test_every_import_goes_down_a_floor():
    bad = _upward(ALL_IMPORTS)
    assert not bad, "imports that point up or sideways:\n" + "\n".join(bad)


@pytest.mark.parametrize("part", sorted(FORBIDDEN))
def test_forbidden_directions(part):
    bad = [
        imp.at
        for imp in ALL_IMPORTS
        if _part(imp.module) == part and _part(imp.target) in FORBIDDEN[part]
    ]
    assert not bad, f"{part} imports {sorted(FORBIDDEN[part])} nowhere; found:\n" + "\n".join(bad)


def test_an_import_hidden_in_a_function_is_caught(tmp_path):
    """The check fails on an import that points up from inside a function: a network file
    reading the policy module."""
    fake = tmp_path / "dipole_trl" / "modules" / "rays.py"
    fake.parent.mkdir(parents=True)
    fake.write_text("def rays():\n    from dipole_trl.policy import make_policy\n")
    imports = _imports_of(fake, src=tmp_path)
    assert [(i.target, i.where) for i in imports] == [("dipole_trl.policy", "function")]
    (bad,) = _upward(imports)
    assert "modules (floor 2) -> policy (floor 4)" in bad

def _cycles(imports: list[Import]) -> list[list[str]]:
    """The import circles between modules (every kind of import counts), each once."""
    graph: dict[str, set[str]] = {}
    for imp in imports:
        if imp.target != imp.module and imp.target != "dipole_trl":
            graph.setdefault(imp.module, set()).add(imp.target)
    found, done = [], set()

    def visit(node: str, path: list[str]) -> None:
        if node in path:
            cycle = path[path.index(node):]
            if frozenset(cycle) not in done:
                done.add(frozenset(cycle))
                found.append([*cycle, node])
            return
        for nxt in sorted(graph.get(node, ())):
            if (node, nxt) not in seen:
                seen.add((node, nxt))
                visit(nxt, [*path, node])

    seen: set[tuple[str, str]] = set()
    for start in sorted(graph):
        visit(start, [])
    return found


def test_no_module_imports_itself_through_others():
    cycles = _cycles(ALL_IMPORTS)
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_circle_check_finds_a_circle(tmp_path):
    pkg = tmp_path / "dipole_trl"
    pkg.mkdir()
    (pkg / "a.py").write_text("from dipole_trl.b import x\n")
    (pkg / "b.py").write_text("def f():\n    from dipole_trl.a import y\n")
    imports = [i for p in sorted(pkg.glob("*.py")) for i in _imports_of(p, src=tmp_path)]
    assert _cycles(imports) == [["dipole_trl.a", "dipole_trl.b", "dipole_trl.a"]]


@pytest.mark.parametrize("module", TORCH_FREE)
def test_the_configuration_layer_imports_no_torch(module):
    """``PolicyConfig`` and the model registry import in a process without torch's cost:
    a config can be read, checked and written where no network is built."""
    import subprocess
    import sys

    heavy = ("torch", "tensordict", "torchrl", "numpy", "mujoco")
    code = f"import sys, {module}; print(sorted(m for m in {heavy!r} if m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True,
        env={"PYTHONPATH": str(SRC), "PATH": ""},
    )  # fmt: skip
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
