"""The recipe's presets, read from ``recipes/offline_dipole.py``, for the bench scripts.

The benchmarks time what the recipe runs, so they read its ``PRESETS`` instead of copying
them (a copy drifts when the preset is re-tuned).
"""

from __future__ import annotations

import functools
import importlib.util
import sys
from pathlib import Path

from dipole_trl.config import PolicyConfig

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "offline_dipole.py"


@functools.cache
def _recipe():
    """The recipe module, loaded once per process."""
    spec = importlib.util.spec_from_file_location("offline_dipole", RECIPE)
    recipe = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = recipe  # dataclasses look their module up there
    spec.loader.exec_module(recipe)
    return recipe


def recipe_preset(name: str):
    """The recipe's ``PRESETS[name]`` (policy fields, run fields) and its ``Config`` class."""
    recipe = _recipe()
    if name not in recipe.PRESETS:
        raise SystemExit(f"preset: got {name!r}, expected one of {sorted(recipe.PRESETS)}")
    return recipe.PRESETS[name], recipe.Config


def preset_policy_fields(name: str, model: str = "dipole") -> dict:
    """The preset's policy fields that ``model`` has (as the recipe applies them)."""
    (policy_fields, _), _ = recipe_preset(name)
    own = PolicyConfig.for_model(model)
    return {k: v for k, v in policy_fields.items() if getattr(own, k) is not None}
