"""Virtual environments built from this interpreter's installed files by symbolic links, offline.

:func:`make_torch_only_venv` holds only torch, torchvision, numpy, tensordict and torchrl
(and what they require): no MuJoCo, gymnasium, tyro or anything else of the project's
dependencies. A GPU machine lent with torch alone, plus the tensordict / torchrl wheels
``bench/gpu.sh`` installs, looks like it. :func:`make_venv` holds the distributions of any
requirement list (the project's own, to install a wheel of the project into).
"""

from __future__ import annotations

import importlib.metadata as metadata
import os
import re
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOTS = ("torch", "torchvision", "numpy", "tensordict", "torchrl")


def _closure(roots=ROOTS) -> list[metadata.Distribution]:
    """The installed distributions ``roots`` need (requirements without extras)."""
    seen: dict[str, metadata.Distribution] = {}
    todo = list(roots)
    while todo:
        name = re.split(r"[ ;<>=!~\[(]", todo.pop().strip(), maxsplit=1)[0]
        key = name.lower().replace("_", "-")
        if not key or key in seen:
            continue
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue  # an optional platform dependency not installed here
        seen[key] = dist
        for req in dist.requires or []:
            if ";" in req:
                marker = req.split(";", 1)[1]
                if "extra" in marker:
                    continue
                from packaging.markers import Marker

                if not Marker(marker).evaluate():
                    continue
            todo.append(req)
    return list(seen.values())


def make_torch_only_venv(root: Path) -> Path:
    """Creates the venv at ``root``; returns its python."""
    return make_venv(root, ROOTS)


def make_venv(root: Path, roots) -> Path:
    """Creates a venv at ``root`` holding the installed distributions ``roots`` need (the
    requirement strings and what they require, without extras); returns its python."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True)
    python = root / "bin" / "python"
    target = Path(
        subprocess.run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    )
    site = Path(sysconfig.get_paths()["purelib"])
    for dist in _closure(roots):
        tops = {Path(str(f)).parts[0] for f in dist.files or []}
        for top in tops:
            source = site / top
            if top not in ("..", "bin", "__pycache__") and source.exists():
                link = target / top
                if not link.exists():
                    os.symlink(source, link)
    return python
